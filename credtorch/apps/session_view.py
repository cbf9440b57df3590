"""How a session's questions are shown to a person, for its terminal (``cred ask``) and web (``cred serve``)
front ends: the routes in the map's units (:func:`present`, :func:`present_round`), one line of text per
route (:func:`route_text`), and the picture of a question (:func:`save_picture`)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np

from credtorch.apps.viz import map_figure
from credtorch.core.types import route_letter
from credtorch.envs.gridworld import GridWorld
from credtorch.envs.street import StreetGrid
from credtorch.safeio import write_atomic

if TYPE_CHECKING:
    from credtorch.apps.session import PendingQuery, PendingRound, Session


#: Units of the features as a person reads them: grid features count entered cells; street features,
#: multiplied back by the map's ``feature_scale`` (:mod:`credtorch.envs.street`), are metres and seconds.
STREET_UNITS = {"length": "m", "travel_time": "s", "ascent": "m"}


def _display_units(mdp) -> tuple[list[str], list[float]]:
    """Per feature: its unit and the factor to it (the map's ``feature_scale``). Grid features count cells;
    street features are metres, seconds and metres of ascent, on the real maps and on the synthetic
    networks (``street_3x3`` and designed ones, whose streets are given in those units:
    :class:`~credtorch.envs.street.StreetGrid`)."""
    D = mdp.feature_dim
    if mdp.meta.get("domain") == "gridworld":
        return ["cells"] * D, [1.0] * D
    scale = [float(s) for s in mdp.meta.get("feature_scale", [1.0] * D)]
    return [STREET_UNITS.get(n, "") for n in mdp.feature_names], scale


def _environment_of(mdp, train_env, train_mdp):
    """The environment to draw a query's MDP on: the training map, or a designed grid / street network
    rebuilt from the MDP's own description."""
    if mdp is train_mdp:
        return train_env
    if mdp.meta.get("domain") == "gridworld":
        labels = mdp.state_labels
        return GridWorld(mdp.name, np.asarray(mdp.meta["terrain"]), tuple(labels[mdp.start]), tuple(labels[mdp.goal]))
    if "street_params" in mdp.meta:
        return StreetGrid(mdp.name, np.asarray(mdp.meta["street_params"]))
    return train_env


def route_text(route: dict) -> str:
    """A presented route (:func:`present`) in one line: its features with names and units."""
    parts = []
    for f in route["features"]:
        unit = "" if not f["unit"] else " cell" if f["unit"] == "cells" and f["value"] == 1 else f" {f['unit']}"
        parts.append(f"{f['name'].replace('_', ' ')} {f['value']:.4g}{unit}")
    return ", ".join(parts)


def shown_routes(shown: dict) -> list[dict]:
    """The routes of a presented question (:func:`present`), in order: a pair's ``[a, b]``."""
    return shown["routes"] if "routes" in shown else [shown["a"], shown["b"]]


def picture_path(session: "Session", round_: int, pair: int = 0) -> Path:
    """The picture of round ``round_``'s question, ``query_NNN.png``; of its pair ``j`` in a round of a
    batch, ``query_NNN_J.png``."""
    return session.folder / (f"query_{round_:03d}_{pair}.png" if pair else f"query_{round_:03d}.png")

def present_round(session: "Session", pending: "PendingRound") -> dict:
    """A round of a batch as a person reads it: ``{"id", "round", "rounds", "type": "pair", "batch",
    "note", "pairs"}``, ``pairs`` each pair as :func:`present` shows a question (with its own ``id`` and
    ``picture``, and ``pair``, its place ``1..``), ``batch`` the session's batch, ``note`` None or the
    line saying the candidates held fewer different pairs (:attr:`PendingRound.note`)."""
    return {"id": pending.id, "round": pending.round, "rounds": session.config.rounds, "type": "pair",
            "batch": session.config.batch, "note": pending.note,
            "pairs": [{**present(session, p), "pair": p.pair} for p in pending.pairs]}

def present(session: "Session", pending: "PendingQuery") -> dict:
    """The question as a person reads it: ``{"id", "round", "rounds", "map", "designed", "type", "k",
    "picture"}`` and its routes, each ``{"states", "moves", "reached_goal", "features": [{"name",
    "value", "unit"}]}`` in the units of the map (street features multiplied back by its
    ``feature_scale``): a pair's as ``"a"`` and ``"b"``; a choice's or ranking's as ``"routes"``, a list
    of ``k`` (each also with its ``"label"``, ``A``, ``B``, ``C``, ...). ``picture``: its file name."""
    mdp = pending.query.env
    units, scale = _display_units(mdp)
    out: dict[str, Any] = {"id": pending.id, "round": pending.round, "rounds": session.config.rounds,
                           "map": mdp.name, "designed": mdp is not session.train,
                           "type": session.config.query_type, "k": pending.query.k,
                           "picture": picture_path(session, pending.round, pending.pair).name}

    def shown(route: dict) -> dict:
        return {"states": route["states"], "moves": len(route["states"]) - 1,
                "reached_goal": route["reached_goal"],
                "features": [{"name": n, "value": v * s, "unit": u} for n, v, s, u in
                             zip(mdp.feature_names, route["features"], scale, units)]}

    if "routes" in pending.description:
        out["routes"] = [{"label": route_letter(i), **shown(r)}
                         for i, r in enumerate(pending.description["routes"])]
    else:
        for side in ("a", "b"):
            out[side] = shown(pending.description[side])
    return out

def save_picture(session: "Session", pending: "PendingQuery") -> Path:
    """Draw the routes of ``pending`` on their map (:func:`credtorch.apps.viz.map_figure`: route ``k`` in
    colour ``k`` of :data:`~credtorch.apps.viz.ROUTE_COLOURS`, the legend naming each route, ``route A:
    ...``, with its features) to ``query_NNN.png``, atomically; returns the path."""
    q = pending.query
    shown = present(session, pending)
    routes = shown_routes(shown)
    labels = [f"route {route_letter(i)}: " + route_text(r) for i, r in enumerate(routes)]
    ask = {"pair": "which route do you prefer?", "choice": "which route is best?",
           "ranking": "order the routes, best first"}[session.config.query_type]
    where = f"round {pending.round}" + (f", pair {pending.pair} of {pending.pairs}" if pending.pair else "")
    title = f"{where}: {ask}" + (f" (designed map {q.env.name})" if shown["designed"] else "")
    fig = map_figure(_environment_of(q.env, session.env, session.train), q.env, [r.states for r in q.routes],
                     labels, title)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
    path = picture_path(session, pending.round, pending.pair)
    write_atomic(path, buf.getvalue())
    return path
