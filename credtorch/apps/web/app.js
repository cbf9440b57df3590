// cred serve's page: shows the current question (GET /api/query), sends answers (POST /api/answer) and
// undos (POST /api/undo), and shows the learned weights (GET /api/belief). credtorch/apps/serve.py documents
// the API. Plain JavaScript, no build step, no library.
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const RETRY_MS = 1500;
  const state = { query: null, busy: false, offline: false, retry: null };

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
      if ((b.id === "undo" || b.id === "undo-finished") && q && q.answers === 0) off = true;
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

  function render(q) {
    state.query = q;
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
      const img = $("picture");
      if (img.getAttribute("src") !== q.picture) img.src = q.picture;
      $("map-name").textContent = q.designed ? `a map designed for this question (${q.map})` : `map ${q.map}`;
      renderRoute($("route-a"), q.a);
      renderRoute($("route-b"), q.b);
    }
    setBusy(false);
  }

  function renderBelief(b) {
    $("belief-caption").textContent =
      `after ${b.answers} of ${b.rounds} answers (${b.samples} samples of the belief)`;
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
    if (!q || q.done) return;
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
    document.addEventListener("keydown", (ev) => {
      if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
      const key = ev.key.toLowerCase();
      if (key === "a" || key === "b") answer(key);
      else if (key === "=") answer("equal");
      else if (key === "u") undo();
    });
    setBusy(true);
    refresh();
  }

  document.addEventListener("DOMContentLoaded", start);
})();
