// cred serve's page: shows the current question (GET /api/query), sends answers (POST /api/answer) and
// undos (POST /api/undo), and shows the learned weights (GET /api/belief). credtorch/apps/serve.py documents
// the API. Plain JavaScript, no build step, no library.
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const RETRY_MS = 1500;
  const state = { query: null, busy: false, offline: false, retry: null, picked: [], pickedFor: null, chosen: [] };
  const WORDS = { a: "route A", b: "route B", equal: "about equal" };
  const ORDINALS = ["1st", "2nd", "3rd", "4th", "5th", "6th", "7th", "8th", "9th"];
  const TITLES = {
    pair: "Which route do you prefer?",
    choice: "Which route is best?",
    ranking: "Order the routes, best first",
  };

  // Whether the question is a round of a batch of pairs (q.pairs), answered all at once.
  function batched(q) {
    return Boolean(q && !q.done && q.pairs);
  }

  // Whether every pair of the round has an answer.
  function roundComplete(q) {
    return batched(q) && q.pairs.every((_, j) => Boolean(state.chosen[j]));
  }

  // Whether the routes clicked so far make a whole answer (a choice: one; a ranking: every route).
  function complete(q) {
    if (!q || q.done || q.type === "pair") return false;
    return q.type === "choice" ? state.picked.length === 1 : state.picked.length === q.k;
  }

  class Offline extends Error {}

  // One request; resolves to {status, data}, rejects with Offline when the server cannot be reached.
  async function api(method, path, body) {
    const init = { method, cache: "no-store" };
    if (body !== undefined) {
      init.headers = { "Content-Type": "application/json" };
      init.body = JSON.stringify(body);
    }
    let response;
    try {
      response = await fetch(path, init);
    } catch (e) {
      throw new Offline(String(e));
    }
    let data;
    try {
      data = await response.json();
    } catch (e) {
      data = { error: `unexpected reply from the server (HTTP ${response.status})` };
    }
    return { status: response.status, data };
  }

  function setStatus(text, kind) {
    const el = $("status");
    el.textContent = text || "";
    el.className = "status" + (kind ? " " + kind : "");
  }

  function setBusy(busy) {
    state.busy = busy;
    const q = state.query;
    for (const b of document.querySelectorAll("button")) {
      let off = busy || state.offline || !q;
      if (b.id === "answer-equal" && q && !q.equal_allowed) off = true;
      if ((b.id === "undo" || b.id === "undo-finished" || b.id === "undo-k") && q && q.answers === 0) off = true;
      if (b.id === "submit-k" && !complete(q)) off = true;
      if (b.id === "reset-k" && state.picked.length === 0) off = true;
      if (b.id === "undo-batch" && q && q.answers === 0) off = true;
      if (b.id === "submit-batch" && !roundComplete(q)) off = true;
      if (b.dataset.word === "equal" && b.dataset.pair !== undefined && q && !q.equal_allowed) off = true;
      b.disabled = off;
    }
    document.body.classList.toggle("busy", busy);
  }

  function number(v) {
    return Number.isInteger(v) ? String(v) : String(Number(v.toPrecision(4)));
  }

  function featureText(f) {
    let unit = f.unit || "";
    if (unit === "cells" && f.value === 1) unit = "cell";
    return `${f.name.replace(/_/g, " ")}: ${number(f.value)}${unit ? " " + unit : ""}`;
  }

  function renderRoute(el, route) {
    el.querySelector(".swatch").style.background = route.colour;
    el.style.borderColor = route.colour;
    el.querySelector(".moves").textContent =
      `${route.moves} moves` + (route.reached_goal ? ", reaches the goal" : ", does not reach the goal");
    const list = el.querySelector(".features");
    list.replaceChildren(...route.features.map((f) => {
      const li = document.createElement("li");
      li.textContent = featureText(f);
      return li;
    }));
  }

  // The K routes of a choice or a ranking as cards to click (route i: #route-k-i).
  function renderRoutesK(q) {
    const box = $("routes-k");
    box.replaceChildren(...q.routes.map((route, i) => {
      const card = document.createElement("article");
      card.className = "route pickable";
      card.id = `route-k-${i}`;
      card.dataset.index = String(i);
      card.tabIndex = 0;
      card.setAttribute("role", "button");
      const h2 = document.createElement("h2");
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      const place = document.createElement("span");
      place.className = "place";
      h2.append(swatch, `Route ${route.label} `, place);
      const moves = document.createElement("p");
      moves.className = "moves";
      const list = document.createElement("ul");
      list.className = "features";
      card.append(h2, moves, list);
      renderRoute(card, route);
      card.addEventListener("click", () => pick(i));
      return card;
    }));
    $("k-instructions").textContent = q.type === "choice"
      ? `Click the best of the ${q.k} routes, then Submit.`
      : `Click the ${q.k} routes in order of preference, best first, then Submit (Reset starts again).`;
    showPicked();
  }

  function showPicked() {
    const q = state.query;
    for (const card of document.querySelectorAll("#routes-k .route")) {
      const at = state.picked.indexOf(Number(card.dataset.index));
      card.classList.toggle("picked", at >= 0);
      card.querySelector(".place").textContent =
        at < 0 ? "" : q.type === "choice" ? "(best)" : `(${ORDINALS[at] || at + 1})`;
    }
    document.body.dataset.picked = state.picked.join(",");
    setBusy(state.busy);
  }

  function pick(i) {
    const q = state.query;
    if (!q || q.done || q.type === "pair" || state.busy) return;
    if (q.type === "choice") state.picked = [i];
    else if (!state.picked.includes(i)) state.picked.push(i);
    showPicked();
  }

  function resetPicked() {
    state.picked = [];
    showPicked();
  }

  function submitK() {
    const q = state.query;
    if (!complete(q)) return;
    const body = q.type === "choice" ? { id: q.id, choice: state.picked[0] } : { id: q.id, ranking: state.picked.slice() };
    post("/api/answer", body, "Saving your answer and computing the next question…");
  }

  // A round of a batch: its pairs one after another (pair j: #batch-pair-j, its buttons #batch-j-a,
  // #batch-j-equal, #batch-j-b), each with its picture, its two routes and its answer.
  function renderBatch(q) {
    const n = q.pairs.length;
    $("batch-pairs").replaceChildren(...q.pairs.map((p, j) => {
      const box = document.createElement("section");
      box.className = "batch-pair";
      box.id = `batch-pair-${j}`;
      const h2 = document.createElement("h2");
      const chosen = document.createElement("span");
      chosen.className = "chosen-text";
      h2.append(`Pair ${j + 1} of ${n} `, chosen);
      const fig = document.createElement("figure");
      const img = document.createElement("img");
      img.src = p.picture;
      img.alt = `the routes of pair ${j + 1} drawn on their map`;
      const cap = document.createElement("figcaption");
      cap.textContent = p.designed ? `a map designed for this question (${p.map})` : `map ${p.map}`;
      fig.append(img, cap);
      const routes = document.createElement("div");
      routes.className = "routes";
      for (const side of ["a", "b"]) {
        const card = document.createElement("article");
        card.className = "route";
        const rh = document.createElement("h2");
        const swatch = document.createElement("span");
        swatch.className = "swatch";
        rh.append(swatch, `Route ${side.toUpperCase()}`);
        const moves = document.createElement("p");
        moves.className = "moves";
        const list = document.createElement("ul");
        list.className = "features";
        card.append(rh, moves, list);
        renderRoute(card, p[side]);
        routes.appendChild(card);
      }
      const buttons = document.createElement("div");
      buttons.className = "buttons";
      for (const word of ["a", "equal", "b"]) {
        const b = document.createElement("button");
        b.id = `batch-${j}-${word}`;
        b.dataset.pair = String(j);
        b.dataset.word = word;
        b.textContent = WORDS[word].replace(/^./, (c) => c.toUpperCase());
        b.addEventListener("click", () => choose(j, word));
        buttons.appendChild(b);
      }
      box.append(h2, fig, routes, buttons);
      return box;
    }));
    $("batch-instructions").textContent = n === 1
      ? "Answer the pair, then Submit the round."
      : `Answer each of the ${n} pairs, then Submit the round: the belief learns from the ${n} answers at once.`;
    $("batch-note").hidden = !q.note;
    $("batch-note").textContent = q.note || "";
    showChosen();
  }

  function showChosen() {
    const q = state.query;
    if (!batched(q)) return;
    q.pairs.forEach((_, j) => {
      for (const word of ["a", "equal", "b"]) {
        const b = $(`batch-${j}-${word}`);
        b.classList.toggle("chosen", state.chosen[j] === word);
        b.setAttribute("aria-pressed", String(state.chosen[j] === word));
      }
      $(`batch-pair-${j}`).querySelector(".chosen-text").textContent =
        state.chosen[j] ? `(${WORDS[state.chosen[j]]})` : "";
    });
    document.body.dataset.chosen = q.pairs.map((_, j) => state.chosen[j] || "").join(",");
    setBusy(state.busy);
  }

  function choose(j, word) {
    const q = state.query;
    if (!batched(q) || state.busy || j >= q.pairs.length) return;
    if (word === "equal" && !q.equal_allowed) return;
    state.chosen[j] = word;
    showChosen();
  }

  function submitBatch() {
    const q = state.query;
    if (!roundComplete(q)) return;
    post("/api/answer", { id: q.id, answers: q.pairs.map((_, j) => state.chosen[j]) },
      "Saving the round's answers and computing the next round…");
  }

  function render(q) {
    state.query = q;
    if (state.pickedFor !== q.id) {  // a new question: nothing clicked yet
      state.picked = [];
      state.chosen = [];
      state.pickedFor = q.id;
    }
    const bar = $("progress-bar");
    bar.style.width = `${Math.min(100, (100 * q.answers) / q.rounds)}%`;
    $("question").dataset.id = q.done ? "" : q.id;
    document.body.dataset.queryId = q.id;
    document.body.dataset.answers = String(q.answers);
    if (q.done) {
      $("round").textContent = `all ${q.rounds} rounds answered`;
      $("question").hidden = true;
      $("finished").hidden = false;
      $("finished-message").textContent = q.message;
    } else {
      $("round").textContent = `round ${q.round} of ${q.rounds}`;
      $("question").hidden = false;
      $("finished").hidden = true;
      $("title").textContent = TITLES[q.type] || TITLES.pair;
      const batch = batched(q);
      $("batch-part").hidden = !batch;
      $("single-figure").hidden = batch;
      if (batch) {
        $("round").textContent = `round ${q.round} of ${q.rounds}: ${q.pairs.length} pair${q.pairs.length > 1 ? "s" : ""}`;
        $("pair-part").hidden = true;
        $("k-part").hidden = true;
        renderBatch(q);
        setBusy(false);
        return;
      }
      const img = $("picture");
      if (img.getAttribute("src") !== q.picture) img.src = q.picture;
      $("map-name").textContent = q.designed ? `a map designed for this question (${q.map})` : `map ${q.map}`;
      const pair = q.type === "pair" || !q.type;
      $("pair-part").hidden = !pair;
      $("k-part").hidden = pair;
      if (pair) {
        renderRoute($("route-a"), q.a);
        renderRoute($("route-b"), q.b);
      } else {
        renderRoutesK(q);
      }
    }
    setBusy(false);
  }

  function renderBelief(b) {
    $("belief-caption").textContent = b.questions === undefined
      ? `after ${b.answers} of ${b.rounds} answers (${b.samples} samples of the belief)`
      : `after ${b.answers} of ${b.rounds} rounds, ${b.questions} answers (${b.samples} samples of the belief)`;
    const pct = (x) => Math.max(0, Math.min(100, ((x + 1) / 2) * 100));
    $("belief-rows").replaceChildren(...b.feature_names.map((name, i) => {
      const m = b.mean[i], s = b.std[i];
      const tr = document.createElement("tr");
      const cell = (text, cls) => {
        const td = document.createElement("td");
        if (cls) td.className = cls;
        if (text !== undefined) td.textContent = text;
        tr.appendChild(td);
        return td;
      };
      cell(name.replace(/_/g, " "));
      cell(`${m >= 0 ? "+" : "−"}${Math.abs(m).toFixed(2)} ± ${s.toFixed(2)}`, "num");
      const track = document.createElement("div");
      track.className = "track";
      const band = document.createElement("div");
      band.className = "band";
      band.style.left = `${pct(m - s)}%`;
      band.style.width = `${pct(m + s) - pct(m - s)}%`;
      const mark = document.createElement("div");
      mark.className = "mark";
      mark.style.left = `${pct(m)}%`;
      track.append(band, mark);
      cell(undefined, "scale").appendChild(track);
      return tr;
    }));
  }

  function goneOffline() {
    state.offline = true;
    setBusy(false);
    setStatus("Lost the connection to cred serve; retrying… (every answer it acknowledged is saved)", "error");
    clearTimeout(state.retry);
    state.retry = setTimeout(() => refresh(), RETRY_MS);
  }

  async function refreshBelief() {
    const r = await api("GET", "/api/belief");
    if (r.status === 200) renderBelief(r.data);
  }

  // Show the current question and the belief; note: a line to show once it is there.
  async function refresh(note, kind) {
    try {
      const r = await api("GET", "/api/query");
      if (r.status !== 200) {
        setBusy(false);
        setStatus(r.data.error, "error");
        return;
      }
      const wasOffline = state.offline;
      state.offline = false;
      render(r.data);
      setStatus(note || (wasOffline ? "Reconnected: the session goes on where it was." : ""), kind);
      await refreshBelief();
    } catch (e) {
      if (e instanceof Offline) goneOffline();
      else throw e;
    }
  }

  async function post(path, body, working) {
    if (state.busy || state.offline || !state.query) return;
    setBusy(true);
    setStatus(working, "working");
    try {
      const r = await api("POST", path, body);
      if (r.status === 200) {
        render(r.data);
        setStatus("");
        await refreshBelief();
      } else if (r.status === 409) {
        await refresh(`${r.data.error}. Showing the current question.`, "notice");
      } else {
        setBusy(false);
        setStatus(r.data.error, "error");
      }
    } catch (e) {
      if (e instanceof Offline) goneOffline();
      else throw e;
    }
  }

  function answer(word) {
    const q = state.query;
    if (!q || q.done || batched(q) || (q.type && q.type !== "pair")) return;
    if (word === "equal" && !q.equal_allowed) return;
    post("/api/answer", { id: q.id, answer: word }, "Saving your answer and computing the next question…");
  }

  function undo() {
    const q = state.query;
    if (!q || q.answers === 0) return;
    post("/api/undo", { id: q.id }, "Taking back the last answer…");
  }

  function start() {
    for (const b of document.querySelectorAll("button[data-answer]")) {
      b.addEventListener("click", () => answer(b.dataset.answer));
    }
    $("undo").addEventListener("click", undo);
    $("undo-finished").addEventListener("click", undo);
    $("undo-k").addEventListener("click", undo);
    $("submit-k").addEventListener("click", submitK);
    $("reset-k").addEventListener("click", resetPicked);
    $("submit-batch").addEventListener("click", submitBatch);
    $("undo-batch").addEventListener("click", undo);
    document.addEventListener("keydown", (ev) => {
      if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
      const key = ev.key.toLowerCase();
      const q = state.query;
      if (batched(q)) {  // a, b, = answer the first pair not yet answered
        const word = key === "=" ? "equal" : key;
        const next = q.pairs.findIndex((_, j) => !state.chosen[j]);
        if ((word === "a" || word === "b" || word === "equal") && next >= 0) choose(next, word);
        else if (key === "enter") submitBatch();
        else if (key === "u") undo();
        return;
      }
      if (q && !q.done && q.type && q.type !== "pair") {
        const n = Number(key);
        if (Number.isInteger(n) && n >= 1 && n <= q.k) pick(n - 1);
        else if (key === "enter") submitK();
        else if (key === "r") resetPicked();
        else if (key === "u") undo();
        return;
      }
      if (key === "a" || key === "b") answer(key);
      else if (key === "=") answer("equal");
      else if (key === "u") undo();
    });
    setBusy(true);
    refresh();
  }

  document.addEventListener("DOMContentLoaded", start);
})();
