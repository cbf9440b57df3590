"""Pictures of maps and routes (matplotlib figures; the caller decides where they go).

Terrain colours are the paper's (Fig. 2): brick red, gravel gray, sand moccasin, grass green. Street
graphs are drawn with osmnx; routes in blue, orange, purple, red, cyan, pink (in that order), the start as a white
circle and the goal as a yellow star. The legend, below the map (outside the axes, so it never covers the
start, the goal or a route), names the start and the goal with their states, every route with its label
(:func:`route_label`: the weights and the route's features, by name) and, on a grid, the terrains.
"""

from __future__ import annotations

from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # headless: figures are written to files, never shown
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
import networkx as nx  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.transforms import ScaledTranslation  # noqa: E402

from credtorch.envs.gridworld import TERRAIN_COLOURS, TERRAINS, GridWorld  # noqa: E402
from credtorch.envs.maps import Environment  # noqa: E402
from credtorch.envs.mdp import TabularMDP  # noqa: E402
from credtorch.envs.street import StreetGrid, StreetMap  # noqa: E402

#: Route ``k``'s colour (a pair's A and B: blue and orange); as many as a query shows routes
#: (:data:`credtorch.core.types.MAX_QUERY_OPTIONS`).
ROUTE_COLOURS = ("tab:blue", "tab:orange", "tab:purple", "tab:red", "tab:cyan", "tab:pink")


def _named(names: Sequence[str], values: Sequence[float], fmt: str) -> str:
    return ", ".join(f"{n} {format(float(v), fmt)}" for n, v in zip(names, values))


def route_label(prefix: str, mdp: TabularMDP, weights=None, trajectory=None) -> str:
    """A legend label naming the features: ``"<prefix>: w = brick -0.4, gravel +0.1, ..."`` for the
    weights ``[D]`` it is optimal for, and a second line ``"Phi = brick 0, gravel 3, ... (N moves)"`` with the
    route's feature totals (:class:`credtorch.core.types.Trajectory`) when given."""
    names = mdp.feature_names
    text = prefix
    if weights is not None:
        text += ": w = " + _named(names, [float(x) for x in weights], "+.2g")
    if trajectory is not None:
        text += ("\n" if weights is not None else ": ") + "Φ = " + _named(
            names, trajectory.features.tolist(), ".3g") + f" ({len(trajectory.actions)} moves)"
    return text


def save_figure(fig: plt.Figure, path, dpi: int = 120) -> None:
    """Write ``fig`` to ``path`` (the format from the suffix), trimmed to what is drawn, and close it."""
    try:
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)


def _endpoint_handles(start_text: str, goal_text: str) -> list:
    return [plt.Line2D([], [], marker="o", ms=9, mfc="white", mec="black", ls="none",
                       label=f"start {start_text}"),
            plt.Line2D([], [], marker="*", ms=13, mfc="gold", mec="black", ls="none", label=f"goal {goal_text}")]


def _legend_below(ax, handles: list, ncol: int) -> None:
    """The legend under the axes (outside them: it covers nothing on the map)."""
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=ncol, fontsize=7,
              frameon=False)


def _route_legend(fig: plt.Figure, ax) -> None:
    """The routes' labels, one per row, right under the map's own legend (start, goal, terrains), and a
    layout that leaves room for both, so a plain ``savefig`` shows everything."""
    handles, labels = ax.get_legend_handles_labels()  # the routes: only they carry labels
    if handles:
        first = ax.get_legend()
        fig.canvas.draw()  # the first legend's height, in inches, does not depend on the layout
        height = first.get_window_extent().height / fig.dpi
        ax.add_artist(first)
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=1, fontsize=7,
                  frameon=False, bbox_transform=ax.transAxes + ScaledTranslation(0, -height, fig.dpi_scale_trans))
    fig.tight_layout()


def map_figure(env: Environment, mdp: TabularMDP, routes: Sequence[Sequence[int]] = (),
               labels: Sequence[str] = (), title: str | None = None) -> plt.Figure:
    """The map with zero or more routes (state indices of ``mdp``) drawn on it, ``labels[k]`` naming route
    ``k`` in the legend (see :func:`route_label`), the start and goal marked and named in the legend."""
    if isinstance(env, GridWorld):
        return _grid_figure(env, mdp, routes, labels, title)
    return _street_figure(env, mdp, routes, labels, title)


def _grid_figure(env: GridWorld, mdp: TabularMDP, routes, labels, title) -> plt.Figure:
    H, W = env.shape
    fig, ax = plt.subplots(figsize=(max(4, W * 0.4), max(4, H * 0.4) + 0.6))
    cmap = ListedColormap([TERRAIN_COLOURS[t] for t in TERRAINS])
    ax.imshow(env.terrain, cmap=cmap, vmin=-0.5, vmax=len(TERRAINS) - 0.5)
    ax.set_xticks(range(W))
    ax.set_yticks(range(H))
    ax.tick_params(labelsize=6)
    ax.set_xticks([x - 0.5 for x in range(1, W)], minor=True)
    ax.set_yticks([y - 0.5 for y in range(1, H)], minor=True)
    ax.grid(which="minor", color="white", linewidth=0.4)
    for k, route in enumerate(routes):
        rc = [mdp.state_labels[s] for s in route]
        jitter = 0.08 * (k - (len(routes) - 1) / 2)
        ax.plot([c + jitter for _, c in rc], [r + jitter for r, _ in rc], "-", lw=2.5,
                color=ROUTE_COLOURS[k % len(ROUTE_COLOURS)], label=labels[k] if k < len(labels) else None)
    sr, sc = env.start
    gr, gc = env.goal
    ax.plot(sc, sr, "o", ms=10, mfc="white", mec="black")
    ax.plot(gc, gr, "*", ms=16, mfc="gold", mec="black")
    handles = _endpoint_handles(f"(row {sr}, col {sc})", f"(row {gr}, col {gc})")
    handles += [Patch(color=TERRAIN_COLOURS[t], label=t) for t in TERRAINS]
    _legend_below(ax, handles, ncol=6)
    ax.set_title(title or env.name)
    _route_legend(fig, ax)
    return fig


def to_scale_positions(G) -> dict:
    """Node positions ``{node: (x, y)}`` of a synthetic street network (no coordinates of its own) that
    draw each street as long as it is: a Kamada-Kawai layout (networkx) whose target distances are the
    shortest-path lengths, started from the network's lattice and scaled by least squares so that one
    drawn unit is one metre. A network of arbitrary street lengths has no exact drawing; the layout keeps
    the drawn lengths close to the real ones (``drawn_lengths`` measures how close)."""
    U = nx.Graph()
    for u, v, d in G.edges(data=True):
        if u != v and (not U.has_edge(u, v) or d["length"] < U[u][v]["length"]):
            U.add_edge(u, v, length=float(d["length"]))
    dist = dict(nx.shortest_path_length(U, weight="length"))
    start = {n: (float(G.nodes[n]["x"]), float(G.nodes[n]["y"])) for n in U.nodes}
    pos = nx.kamada_kawai_layout(U, dist=dist, pos=start)
    drawn = [float(np.hypot(*(np.asarray(pos[u]) - np.asarray(pos[v])))) for u, v in U.edges]
    real = [d["length"] for _, _, d in U.edges(data=True)]
    k = float(np.dot(drawn, real) / np.dot(drawn, drawn))  # metres per layout unit
    return {n: (k * float(x), k * float(y)) for n, (x, y) in pos.items()}


def drawn_lengths(G, pos) -> tuple[np.ndarray, np.ndarray]:
    """``(drawn, real)`` ``[E]``: each street's length in a drawing with positions ``pos``, and its length."""
    drawn, real = [], []
    for u, v, d in G.edges(data=True):
        if u < v:
            drawn.append(float(np.hypot(pos[u][0] - pos[v][0], pos[u][1] - pos[v][1])))
            real.append(float(d["length"]))
    return np.asarray(drawn), np.asarray(real)


def _scale_bar(ax) -> None:
    """A bar of a round number of metres in the lower right corner of a drawing in metres."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    target = (x1 - x0) / 5
    bar = float(10 ** np.floor(np.log10(target)))
    bar *= 5 if target / bar >= 5 else 2 if target / bar >= 2 else 1
    x, y = x1 - (x1 - x0) * 0.04 - bar, y0 + (y1 - y0) * 0.04
    ax.plot([x, x + bar], [y, y], "-", color="black", lw=2)
    ax.annotate(f"{bar:g} m", (x + bar / 2, y), xytext=(0, 3), textcoords="offset points", ha="center",
                va="bottom", fontsize=7)


def _street_figure(env: StreetMap | StreetGrid, mdp: TabularMDP, routes, labels, title) -> plt.Figure:
    import osmnx as ox  # lazy: heavy package osmnx, imported only when used

    G = env.to_graph() if isinstance(env, StreetGrid) else env.graph
    if isinstance(env, StreetGrid):  # drawn to scale, each street labelled with its length
        for n, (x, y) in to_scale_positions(G).items():
            G.nodes[n].update(x=x, y=y)
    if "crs" not in G.graph:
        G.graph["crs"] = "EPSG:3857"  # synthetic planar coordinates in metres: drawn as they are
    fig, ax = ox.plot_graph(G, show=False, close=False, bgcolor="white", node_color="black", node_size=8,
                            edge_color="#999999", edge_linewidth=0.8, figsize=(7, 7))
    for k, route in enumerate(routes):
        nodes = [mdp.state_labels[s] for s in route]
        colour = ROUTE_COLOURS[k % len(ROUTE_COLOURS)]
        if len(nodes) > 1:  # along the streets' geometry
            # earlier routes wider, so a later route on the same streets leaves them visible
            ox.plot_graph_route(G, nodes, ax=ax, route_color=colour, route_linewidth=3 + 3 * (len(routes) - 1 - k),
                                route_alpha=0.8, orig_dest_size=0, show=False, close=False)
        if k < len(labels):
            ax.plot([], [], "-", lw=3 + 3 * (len(routes) - 1 - k), color=colour, label=labels[k])
    for node, style in ((env.start, dict(marker="o", ms=11, mfc="white", mec="black")),
                        (env.goal, dict(marker="*", ms=18, mfc="gold", mec="black"))):
        ax.plot(float(G.nodes[node]["x"]), float(G.nodes[node]["y"]), linestyle="none", zorder=5, **style)
    if isinstance(env, StreetGrid):
        for u, v, d in G.edges(data=True):
            if u < v:
                ax.annotate(f"{d['length']:.3g} m", ((G.nodes[u]["x"] + G.nodes[v]["x"]) / 2,
                                                     (G.nodes[u]["y"] + G.nodes[v]["y"]) / 2),
                            fontsize=7, color="#444444", ha="center", va="center",
                            bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.8))
        _scale_bar(ax)
    handles = _endpoint_handles(f"(node {env.start})", f"(node {env.goal})")
    _legend_below(ax, handles, ncol=2)
    ax.set_title(title or env.name)
    _route_legend(fig, ax)
    if env.name in ("helsinki", "karhula", "san_francisco") or not isinstance(env, StreetGrid):
        ax.annotate("(c) OpenStreetMap contributors, ODbL", (0.01, 0.01), xycoords="axes fraction",
                    fontsize=7, color="#555555")
    return fig
