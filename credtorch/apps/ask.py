"""``cred ask``: a person answers a session's preference queries in this terminal, one answer a line from
standard input; the session itself (its durable log, its belief rebuilt from the log) is
:mod:`credtorch.apps.session`."""

from __future__ import annotations

import sys
from pathlib import Path

from credtorch.apps.session import (RUN_FILE, SAMPLES_FILE, NoQuery, PendingQuery, Session, add_session_arguments, read_config,
                                    route_text, session_config)

HELP = "answer a (route A), b (route B), = (about equal), u (undo the last answer) or q (quit)"


def _print_weights(session: Session, out) -> None:
    s = session.belief_summary()
    n = session.belief.samples.shape[0]
    out.write(f"learned weights after {s['answers']} of {s['rounds']} answers "
              f"(posterior mean +- standard deviation over {n} samples):\n")
    width = max(len(name) for name in s["feature_names"])
    for name, m, sd in zip(s["feature_names"], s["mean"], s["std"]):
        out.write(f"  {name:>{width}} {m:+.3f} +- {sd:.3f}\n")
    out.flush()


def _print_question(session: Session, pending: PendingQuery, picture: Path, out) -> None:
    shown = session.present(pending)
    where = f"the designed map {shown['map']}" if shown["designed"] else f"map {shown['map']}"
    out.write(f"\nround {pending.round} of {session.config.rounds}, {where} (picture: {picture})\n")
    from credtorch.apps.viz import ROUTE_COLOURS

    for k, side in enumerate(("a", "b")):
        r, colour = shown[side], ROUTE_COLOURS[k].removeprefix("tab:")
        goal = "" if r["reached_goal"] else ", does not reach the goal"
        out.write(f"  route {side.upper()} ({colour}): {r['moves']} moves{goal}; {route_text(r)}\n")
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
        out.write(f"{state} session {folder}: method {c.method} on {c.train_map}, {session.num_answers} of "
                  f"{c.rounds} rounds answered\n{HELP}\n")
        if session.num_answers:
            _print_weights(session, out)
        while not session.finished:
            try:
                pending = session.current_query()
            except NoQuery as e:
                out.write(f"{e}\n")
                return 0
            _print_question(session, pending, session.save_picture(pending), out)
            while True:
                out.write(f"round {pending.round}: route A or route B? [a/b/=/u/q] ")
                out.flush()
                line = inp.readline()
                if line == "":
                    out.write(f"\nend of input: {session.num_answers} answers saved in {folder}; resume with "
                              f"cred ask --session {folder}\n")
                    return 0
                if not inp.isatty():  # answers piped in: show them after the prompt, as a terminal would
                    out.write(line if line.endswith("\n") else line + "\n")
                word = line.strip().lower()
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


def register(groups: dict) -> None:
    """Add ``cred ask`` to the top-level subcommands."""
    p = groups["cred"].add_parser(
        "ask", help="answer preference queries yourself in this terminal (a session that survives a crash)",
        description="Each round shows two routes (a picture DIR/query_NNN.png and their features) and reads "
                    "one answer a line: a, b, = (about equal), u (undo), q (quit). Every answer is on disk "
                    "(DIR/answers.jsonl, fsynced) before the next question; 'cred ask --session DIR' resumes.")
    add_session_arguments(p)
    p.set_defaults(func=cmd_ask)
