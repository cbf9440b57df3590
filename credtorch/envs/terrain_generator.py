"""Random 15 x 15 terrain maps like the bundled ones: the training distribution of the grid VAE.

Environment design (paper, Sec. V-A) runs Bayesian optimisation over the latent space of a VAE trained
on "the distribution of environments". The paper's maps were written by GPT-4 and its training set is not
published; this generator draws maps with the structure of the four bundled maps (``arid_highlands``,
``crossroads_pass``, ``coastal_village``, ``forest_desert``): a grass side and a sand side, a gravel track
along the edge of the grass, and brick roads of axis-aligned segments lined with gravel verges, so that a
route from the top-left start to the bottom-right goal trades a longer road against a shorter walk over
worse terrain.

It is deliberately low-dimensional: about six continuous factors (orientation and share of the grass, three
positions of the main road, one of the cross road) and a few coin flips. That is what a 5-dimensional VAE
latent can hold: from free-form noise fields, several random roads and random-walk tracks the VAE
reconstructs only the grass/sand layout and never decodes a road, so environment design would never see
brick. Gravel verges make each road a three-cell band that the VAE learns to place.

A map is drawn in layers, each over the one before (indices into :data:`credtorch.envs.gridworld.TERRAINS`:
brick 0, gravel 1, sand 2, grass 3):

1. **Land**: a direction ``u`` at a uniform random angle and a grass share ``p ~ U(0.25, 0.65)``; the
   cells whose offset from the map centre has the largest projections on ``u`` (the top ``p`` quantile)
   are grass, the rest sand: a straight (staircase) boundary at any angle, as in ``forest_desert``.
2. **Edge track**: with probability 0.7, every sand cell 4-adjacent to grass becomes gravel.
3. **Main road**: from a uniform random cell of the top or left border (coin flip) to one of the bottom or
   right border (coin flip), of axis-aligned legs: top -> bottom runs down, across at a uniform random row
   ``1..H-2`` and down again (a Z), left -> right likewise with a random column, top -> right runs down then
   right (an L), left -> bottom right then down.
4. **Cross road**: with probability 0.5, one straight road across the whole map, a full row or (coin flip) a
   full column at a uniform random index ``2..H-3`` (``2..W-3``), as in ``crossroads_pass``.
5. **Verges**: every non-brick 4-neighbour of a road cell becomes gravel; then the road cells become brick.

Every map has brick, gravel and sand, and nearly every map has grass too. Mean terrain shares (brick 0.11,
gravel 0.22, sand 0.36, grass 0.32) are close to those of the bundled maps (brick 0.12-0.22, gravel
0.17-0.27, sand 0.18-0.42, grass 0.16-0.40). Randomness comes only from the explicit generator passed
in; nothing touches global random state.
"""

from __future__ import annotations

import numpy as np

from credtorch.envs.gridworld import TERRAINS

BRICK, GRAVEL, SAND, GRASS = (TERRAINS.index(t) for t in ("brick", "gravel", "sand", "grass"))

#: Shape of the paper's GridWorld maps.
DEFAULT_SHAPE: tuple[int, int] = (15, 15)


def generate_terrain(rng: np.random.Generator, shape: tuple[int, int] = DEFAULT_SHAPE) -> np.ndarray:
    """One random terrain map (see the module docstring for the distribution).

    Args:
        rng: the only source of randomness; the map is a function of its state.
        shape: ``(H, W)``, each at least 5.

    Shapes:
        returns ``[H, W]`` int64, terrain indices into :data:`TERRAINS`.
    """
    H, W = shape
    if H < 5 or W < 5:
        raise ValueError(f"terrain maps need at least 5 x 5 cells, got {H} x {W}")
    grass = _grass(rng, H, W)  # [H, W] bool
    terrain = np.where(grass, GRASS, SAND).astype(np.int64)
    if rng.random() < 0.7:
        terrain[_ring(grass)] = GRAVEL
    road = _main_road(rng, H, W)  # [H, W] bool
    if rng.random() < 0.5:
        if rng.random() < 0.5:
            road[int(rng.integers(2, H - 2)), :] = True
        else:
            road[:, int(rng.integers(2, W - 2))] = True
    terrain[_ring(road)] = GRAVEL
    terrain[road] = BRICK
    return terrain


def generate_dataset(n: int, seed: int, shape: tuple[int, int] = DEFAULT_SHAPE) -> np.ndarray:
    """``n`` maps from ``np.random.default_rng(seed)``; the same ``(n, seed, shape)`` gives the same maps.

    Shapes:
        returns ``[n, H, W]`` int64.
    """
    rng = np.random.default_rng(seed)
    out = np.empty((n, *shape), dtype=np.int64)
    for i in range(n):
        out[i] = generate_terrain(rng, shape)
    return out


# -- layers ----------------------------------------------------------------------------------------------
def _grass(rng: np.random.Generator, H: int, W: int) -> np.ndarray:
    """Grass where the projection on a random direction is in the top ``p`` quantile. ``[H, W]`` bool."""
    angle = rng.uniform(0.0, 2 * np.pi)
    rows, cols = np.meshgrid(np.arange(H) - (H - 1) / 2, np.arange(W) - (W - 1) / 2, indexing="ij")
    f = rows * np.cos(angle) + cols * np.sin(angle)  # [H, W]
    share = rng.uniform(0.25, 0.65)
    return f > np.quantile(f, 1.0 - share)


def _ring(mask: np.ndarray) -> np.ndarray:
    """Cells outside ``mask`` that are 4-adjacent to a cell of it. ``[H, W]`` bool."""
    near = np.zeros_like(mask)
    near[1:, :] |= mask[:-1, :]
    near[:-1, :] |= mask[1:, :]
    near[:, 1:] |= mask[:, :-1]
    near[:, :-1] |= mask[:, 1:]
    return near & ~mask


def _main_road(rng: np.random.Generator, H: int, W: int) -> np.ndarray:
    """A road from the top or left border to the bottom or right border, in axis-aligned legs."""
    from_top, to_bottom = bool(rng.random() < 0.5), bool(rng.random() < 0.5)
    start = (0, int(rng.integers(W))) if from_top else (int(rng.integers(H)), 0)
    end = (H - 1, int(rng.integers(W))) if to_bottom else (int(rng.integers(H)), W - 1)
    if from_top and to_bottom:  # Z: down, across at row m, down
        m = int(rng.integers(1, H - 1))
        corners = [start, (m, start[1]), (m, end[1]), end]
    elif not from_top and not to_bottom:  # Z: right, down at column m, right
        m = int(rng.integers(1, W - 1))
        corners = [start, (start[0], m), (end[0], m), end]
    elif from_top:  # L: down to the exit row, then right
        corners = [start, (end[0], start[1]), end]
    else:  # L: right to the exit column, then down
        corners = [start, (start[0], end[1]), end]
    road = np.zeros((H, W), dtype=bool)
    for (r0, c0), (r1, c1) in zip(corners[:-1], corners[1:]):
        road[min(r0, r1):max(r0, r1) + 1, min(c0, c1):max(c0, c1) + 1] = True
    return road
