"""Environment design on MO-Gymnasium's minecart: what each mine yields, as a box.

``minecart-deterministic-v0`` has five mines at fixed places and two ores. Each MINE action at rest inside
a mine's radius runs the environment's ``mine()`` once per frame (``frame_skip`` = 4 times): every call
adds the mine's yield ``y_m`` ``[2]`` to the cart's load, scaled down to the room left when it would
overflow the capacity (1.5), and the load is sold at the base when the episode ends (MO-Gymnasium's
``Minecart.mine`` and ``step``). The deterministic configuration's yields are the means of normal
distributions of standard deviation 0 (``mine_config_det.json``).

The design space ``theta`` ``[10]`` is the yields of every mine, ``theta[2 m + i] = y_m[i]`` in
:data:`YIELD_RANGE`: it changes what a route gains, not what it costs (the drives and the fuel are those
of the real environment). A designed environment is the real one (``mo_gymnasium.make``, TimeLimit
included) with its mines' distributions replaced before the reset (:func:`make_designed`); a designed map
is named by its yields, ``mo:minecart-deterministic-v0 yields 0.2,0,...``.

:func:`delivered` is the ore a plan sells under any yields, the environment's capping rule written over
arrays; a test replays plans in designed environments against it. The mines' positions, the base and the
fuel costs are not in the space: positions would change every drive (a new search per layout), and the
fuel costs are module constants of MO-Gymnasium's minecart, not settings of an environment.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from credtorch.envs.design_space import DesignSpace
from credtorch.envs.gym_rollout import EnvironmentPool
from credtorch.envs.mo_rollout import make_mo_env
from credtorch.errors import CredError

ENV_ID = "minecart-deterministic-v0"
PREFIX = "mo:"
#: Each yield's range (an ore per MINE frame; the default mines yield 0 to 0.2).
YIELD_RANGE = (0.0, 0.25)
MINES, ORES = 5, 2


def _make():
    return make_mo_env(ENV_ID)


class FixedYield:
    """A mine's yield of one ore that never varies: what the environment reads of its distributions
    (``rvs()``, and ``args`` ``(mean, std)`` for its ``pareto_front``), without building a frozen
    ``scipy.stats.norm`` of standard deviation 0 (about 0.6 ms each)."""

    def __init__(self, value: float) -> None:
        self.value = float(value)
        self.args = (self.value, 0.0)

    def rvs(self) -> float:
        return self.value


def set_yields(env, yields) -> None:
    """Give the mines of minecart ``env`` the yields ``[MINES, ORES]`` (:class:`FixedYield`: the deterministic
    configuration's normal distributions of standard deviation 0 always yield their mean)."""
    y = np.asarray(yields, dtype=np.float64).reshape(MINES, ORES)
    for mine, row in zip(env.unwrapped.mines, y):
        mine.distributions = [FixedYield(v) for v in row]


class DesignedMaker:
    """``make()`` of a designed map: a ``minecart-deterministic-v0`` whose mines yield ``yields`` ``[MINES,
    ORES]``. Every designed map draws from one :attr:`pool` (a reused environment gets this map's yields,
    :meth:`prepare`, and is reset before every episode, which restores the cart), since making one costs
    about 35 ms (its mines build frozen scipy distributions, and a copy rebuilds them too)."""

    pool = EnvironmentPool()

    def __init__(self, yields) -> None:
        self.yields = np.asarray(yields, dtype=np.float64).reshape(MINES, ORES).copy()

    def __call__(self):
        env = self.pool.pop()
        env = _make() if env is None else env
        self.prepare(env)
        return env

    def prepare(self, env) -> None:
        set_yields(env, self.yields)


def make_designed(yields):
    """A ``minecart-deterministic-v0`` whose mines yield ``yields`` ``[MINES, ORES]`` (from the designed maps'
    pool: :class:`DesignedMaker`)."""
    return DesignedMaker(yields)()


def default_yields() -> np.ndarray:
    """The deterministic configuration's yields ``[MINES, ORES]`` (float64)."""
    env = _make()
    y = np.array([[float(d.args[0]) for d in m.distributions] for m in env.unwrapped.mines], dtype=np.float64)
    env.close()
    return y


def map_name(yields) -> str:
    """``mo:minecart-deterministic-v0 yields a,b,...`` (10 values, 3 significant digits)."""
    flat = np.asarray(yields, dtype=np.float64).reshape(-1)
    return f"{PREFIX}{ENV_ID} yields {','.join(f'{v:.3g}' for v in flat)}"


def delivered(load: torch.Tensor, yields: torch.Tensor, mines: torch.Tensor, capacity: float = 1.5,
              frame_skip: int = 4) -> torch.Tensor:
    """The load ``[..., ORES]`` after ``mines`` ``[...]`` MINE actions at a mine yielding ``yields``
    ``[..., ORES]``, from ``load`` ``[..., ORES]`` (float64). Each action runs the environment's ``mine()``
    ``frame_skip`` times; each call adds the yield, scaled by ``room / total`` where the yield's total
    exceeds the room left. The calls add whole yields until one no longer fits, that one fills the cart
    and the rest add nothing, so ``n`` calls add ``y * min(n, room / total)`` (``room`` the capacity left
    at the start): the sequential rule in closed form, equal to it up to rounding."""
    load = load.to(torch.float64)
    y = yields.to(torch.float64)
    calls = (mines.to(torch.long) * int(frame_skip)).to(torch.float64)
    total = y.sum(dim=-1)
    room = (capacity - load.sum(dim=-1)).clamp_min(0.0)
    times = torch.where(total > 0, torch.minimum(calls, room / torch.where(total > 0, total, torch.ones_like(total))),
                        torch.zeros_like(total))
    return load + y * times[..., None]


class MinecartYieldSpace(DesignSpace):
    """The mines' yields in :data:`YIELD_RANGE` (module docstring). ``serve(yields [MINES, ORES]) -> env``
    makes the designed map that the methods run (the learned layer binds its layout-conditioned policy to
    it: :func:`credtorch.learned.minecart_design.designed_environment`); ``check(env, weights [n, 3]) ->
    bool``, where given, says whether a designed map may be shown (:class:`credtorch.queries.rollout_methods.
    RolloutDesign`)."""

    name = "minecart_yields"

    def __init__(self, serve: Callable[[np.ndarray], object], check: Callable | None = None) -> None:
        self.serve = serve
        self.check = check

    @property
    def bounds(self) -> torch.Tensor:
        d = MINES * ORES
        return torch.tensor([[YIELD_RANGE[0]] * d, [YIELD_RANGE[1]] * d], dtype=torch.float64)

    def environments(self, theta: torch.Tensor) -> list:
        theta = torch.as_tensor(theta, dtype=torch.float64).reshape(-1, MINES * ORES)
        lo, hi = YIELD_RANGE
        if bool(((theta < lo - 1e-12) | (theta > hi + 1e-12)).any()):
            raise CredError(f"minecart yields must lie in [{lo}, {hi}]")
        return [self.serve(row.numpy().reshape(MINES, ORES)) for row in theta]
