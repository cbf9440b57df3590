"""``cred ask``: a person answers a session's preference queries in this terminal, one answer a line from
standard input; the session itself (its durable log, its belief rebuilt from the log) is
:mod:`credtorch.apps.session`."""

from __future__ import annotations

import sys
from pathlib import Path

from credtorch.apps.session import NoQuery, PendingQuery, Session
from credtorch.apps.session_config import (RUN_FILE, SAMPLES_FILE, add_session_arguments, parse_typed_answer,
                                           read_config, session_config)
from credtorch.apps.session_view import present, route_text, save_picture, shown_routes
from credtorch.apps.viz import ROUTE_COLOURS
from credtorch.core.types import route_letter
from credtorch.errors import CredError

HELP = "answer a (route A), b (route B), = (about equal), u (undo the last answer) or q (quit)"


def help_line(query_type: str, k: int) -> str:
    """The one line of help of a session asking ``query_type`` of ``k`` routes (a pair's: :data:`HELP`)."""
    last = route_letter(k - 1).lower()
    if query_type == "choice":
        return f"answer the best route's number 1..{k} or letter a..{last}, u (undo the last answer) or q (quit)"
    if query_type == "ranking":
        example = " ".join(str(i + 1) for i in reversed(range(k)))
        return (f"answer every route once, best first, by number or letter (e.g. {example}), u (undo the last "
                "answer) or q (quit)")
    return HELP


def _prompt(query_type: str, k: int, round_: int) -> str:
    last = route_letter(k - 1).lower()
    if query_type == "choice":
        return f"round {round_}: which route is best? [1-{k} or a-{last}/u/q] "
    if query_type == "ranking":
        return f"round {round_}: order the routes, best first [e.g. {' '.join(str(i + 1) for i in range(k))}/u/q] "
    return f"round {round_}: route A or route B? [a/b/=/u/q] "


#: The help of a session that asks a batch of pairs a round.
BATCH_HELP = ("answer each pair of the round a (route A), b (route B) or = (about equal); u takes back the "
              "previous pair's answer (at a round's first pair: the whole last round), q quits")


def _print_weights(session: Session, out) -> None:
    s = session.belief_summary()
    n = session.belief.samples.shape[0]
    after = (f"{s['answers']} of {s['rounds']} rounds ({s['questions']} answers)" if session.batched
             else f"{s['answers']} of {s['rounds']} answers")
    out.write(f"learned weights after {after} "
              f"(posterior mean +- standard deviation over {n} samples):\n")
    width = max(len(name) for name in s["feature_names"])
    for name, m, sd in zip(s["feature_names"], s["mean"], s["std"]):
        out.write(f"  {name:>{width}} {m:+.3f} +- {sd:.3f}\n")
    out.flush()


def _print_question(session: Session, pending: PendingQuery, picture: Path, out) -> None:
    shown = present(session, pending)
    where = f"the designed map {shown['map']}" if shown["designed"] else f"map {shown['map']}"
    pair = f", pair {pending.pair} of {pending.pairs}" if pending.pair else ""
    out.write(f"\nround {pending.round} of {session.config.rounds}{pair}, {where} (picture: {picture})\n")

    numbered = shown["type"] != "pair"
    for k, r in enumerate(shown_routes(shown)):
        colour = ROUTE_COLOURS[k].removeprefix("tab:")
        goal = "" if r["reached_goal"] else ", does not reach the goal"
        name = f"{k + 1} = {route_letter(k)}" if numbered else route_letter(k)
        out.write(f"  route {name} ({colour}): {r['moves']} moves{goal}; {route_text(r)}\n")
    out.flush()


def cmd_ask(args) -> int:
    """``cred ask``: a person answers in this terminal, one answer a line from standard input."""
    out, inp = sys.stdout, sys.stdin
    folder = Path(args.session)
    stored = read_config(folder)
    config = session_config(args)
    with Session.open(folder, config) as session:
        for note in session.notices:
            sys.stderr.write(f"cred ask: {note}\n")
        c = session.config
        state = "resumed" if stored is not None else "new"
        helped = BATCH_HELP if session.batched else help_line(c.query_type, c.k)
        asks = "" if c.query_type == "pair" else f", asking a {c.query_type} of {c.k} routes"
        if session.batched:
            asks += f", asking {c.batch} pairs a round ({c.batch_method})"
        n = len(c.demonstrations)
        if n:
            asks += f", started from {n} demonstration{'s' if n > 1 else ''}"
        out.write(f"{state} session {folder}: method {c.method} on {c.train_map}{asks}, {session.num_answers} of "
                  f"{c.rounds} rounds answered\n{helped}\n")
        if session.num_answers:
            _print_weights(session, out)
        if session.batched:
            return _ask_rounds(session, folder, inp, out)
        while not session.finished:
            try:
                pending = session.current_query()
            except NoQuery as e:
                out.write(f"{e}\n")
                return 0
            _print_question(session, pending, save_picture(session, pending), out)
            while True:
                out.write(_prompt(c.query_type, c.k, pending.round))
                out.flush()
                line = inp.readline()
                if line == "":
                    out.write(f"\nend of input: {session.num_answers} answers saved in {folder}; resume with "
                              f"cred ask --session {folder}\n")
                    return 0
                if not inp.isatty():  # answers piped in: show them after the prompt, as a terminal would
                    out.write(line if line.endswith("\n") else line + "\n")
                word = line.strip().lower()
                if c.query_type != "pair" and word not in ("u", "q"):
                    try:
                        answer = parse_typed_answer(word, c.query_type, c.k)
                    except CredError as e:  # one line, the same question again, nothing written
                        out.write(f"{e}\n")
                        continue
                    session.submit(answer)
                    _print_weights(session, out)
                    break
                if word in ("a", "b", "=") and (word != "=" or c.equal_band > 0):
                    session.submit(word)
                    _print_weights(session, out)
                    break
                if word == "u":
                    if session.undo():
                        out.write(f"took back the answer of round {pending.round - 1}; asking it again\n")
                        _print_weights(session, out)
                        break
                    out.write("nothing to undo yet\n")
                    continue
                if word == "q":
                    out.write(f"quit: {session.num_answers} answers saved in {folder}; resume with "
                              f"cred ask --session {folder}\n")
                    return 0
                extra = " ('=' is off: this session's equal band is 0)" if word == "=" else ""
                out.write(f"{HELP}{extra}\n")
        out.write(f"all {c.rounds} rounds answered: {folder}/{RUN_FILE} and {SAMPLES_FILE} hold the learned "
                  f"belief (cred evaluate --run {folder} --map MAP)\n")
        out.flush()
    return 0


def _rounds(n: int) -> str:
    return f"{n} round{'' if n == 1 else 's'}"


def _ask_rounds(session: Session, folder: Path, inp, out) -> int:
    """The rounds of a session that asks a batch of pairs: each pair's answer read in turn (kept in memory
    until the round's last), then the round's answers recorded at once (:meth:`Session.submit_round`)."""
    c = session.config
    while not session.finished:
        try:
            pending = session.current_round()
        except NoQuery as e:
            out.write(f"{e}\n")
            return 0
        if pending.note:
            out.write(f"round {pending.round}: {pending.note}\n")
        given: list[str] = []
        shown_for = -1
        while len(given) < len(pending.pairs):
            pair = pending.pairs[len(given)]
            if shown_for != len(given):
                _print_question(session, pair, save_picture(session, pair), out)
                shown_for = len(given)
            out.write(f"round {pending.round}, pair {pair.pair} of {pair.pairs}: route A or route B? [a/b/=/u/q] ")
            out.flush()
            line = inp.readline()
            unsaved = (f" (round {pending.round}'s answers so far, {len(given)}, are not saved: a round is saved "
                       "when all its pairs are answered)") if given else ""
            if line == "":
                out.write(f"\nend of input: {_rounds(session.num_answers)} saved in {folder}{unsaved}; resume with "
                          f"cred ask --session {folder}\n")
                return 0
            if not inp.isatty():
                out.write(line if line.endswith("\n") else line + "\n")
            word = line.strip().lower()
            if word in ("a", "b", "=") and (word != "=" or c.equal_band > 0):
                given.append(word)
            elif word == "u" and given:
                given.pop()
                out.write(f"took back the answer to pair {len(given) + 1}; asking it again\n")
            elif word == "u":
                undone = len(session.log[-1].get("batch") or []) if session.num_answers else 0
                if session.undo():
                    out.write(f"took back the {undone} answers of round {pending.round - 1}; asking it again\n")
                    _print_weights(session, out)
                    break
                out.write("nothing to undo yet\n")
            elif word == "q":
                out.write(f"quit: {_rounds(session.num_answers)} saved in {folder}{unsaved}; resume with "
                          f"cred ask --session {folder}\n")
                return 0
            else:
                extra = " ('=' is off: this session's equal band is 0)" if word == "=" else ""
                out.write(f"{BATCH_HELP}{extra}\n")
        else:
            session.submit_round(given, pending.id)
            _print_weights(session, out)
    out.write(f"all {c.rounds} rounds answered: {folder}/{RUN_FILE} and {SAMPLES_FILE} hold the learned "
              f"belief (cred evaluate --run {folder} --map MAP)\n")
    out.flush()
    return 0


def register(groups: dict) -> None:
    """Add ``cred ask`` to the top-level subcommands."""
    p = groups["cred"].add_parser(
        "ask", help=groups["help"]["ask"],
        description="Each round shows two routes (a picture DIR/query_NNN.png and their features) and reads "
                    "one answer a line: a, b, = (about equal), u (undo), q (quit). With --query-type choice it "
                    "shows K routes (--k) and reads the best one's number or letter (2 or b); with ranking, "
                    "every route once, best first (2 1 3). With --batch B a round shows B pairs, one after "
                    "another, each answered a, b or =, and the belief learns from the round's B answers at once. "
                    "Every answer is on disk "
                    "(DIR/answers.jsonl, fsynced) before the next question; 'cred ask --session DIR' resumes.")
    add_session_arguments(p)
    p.set_defaults(func=cmd_ask)
