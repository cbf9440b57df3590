"""Environments that are run, not compiled: any Gymnasium environment plus a feature function.

Where a map cannot be compiled into a :class:`~credtorch.envs.mdp.TabularMDP` (continuous state, or a
state too large to enumerate), a :class:`RolloutEnvironment` is the map: trajectories are episodes of the
real environment, run from its reset state for at most its time limit ``T`` moves (``terminated`` ends an
episode, as the environment says; an episode still running after ``T`` moves is truncated, as Gymnasium's
``TimeLimit`` truncates it), and ``Phi(xi)`` is the user's feature function of the episode (APReL's
``feature_func(trajectory)``), by default the sum of the environment's vector rewards (MO-Gymnasium:
``Phi = sum_t r_t``, so ``w . Phi`` is its linearly scalarised undiscounted return).

What each method needs from it (:mod:`credtorch.queries.rollout_methods`):

- RR: random episodes (uniform random actions), nothing else;
- MBP and CR: a *policy for a weight*, ``policy(obs [N, obs_dim], w [N, D]) -> actions [N]``: here the
  weight-conditioned meta-policy (:mod:`credtorch.nn.mo_q_network`), which replaces the paper's one RL
  policy per sampled weight; an environment without one runs RR only;
- the metrics: the reward difference of the belief's policies against the truth's, both run by the policy
  (:func:`credtorch.core.metrics.rollout_policy_metrics`); policy accuracy and Jaccard count states and are not defined
  on continuous states (NaN);
- environment design: where the domain has a design space of rollout maps (minecart's mines' yields,
  :mod:`credtorch.envs.minecart_design`), MBP+ED and CRED by BO over it
  (:class:`credtorch.queries.rollout_methods.RolloutDesign`); elsewhere not offered.

The environment must be deterministic from its reset state (``reset(seed=reset_seed)`` every episode) for
a trajectory shown to a person to be the trajectory its features describe; :meth:`RolloutEnvironment.check`
runs one action sequence twice and refuses the environment if the two episodes differ.

Bad input (:class:`~credtorch.errors.CredError`, one line): an environment id that does not exist, a feature
function of the wrong shape or with NaN, a vector reward of another dimension than the feature names, an
action space that is not discrete, an environment none of whose checked episodes terminates within its time
limit (when ``must_terminate``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Callable, Sequence

import numpy as np
import torch

from credtorch.core.types import Trajectory
from credtorch.envs.mdp import MODELS
from credtorch.envs.registry import register_domain
from credtorch.errors import CredError, reason

#: ``feature_fn(episode) -> Phi`` ``[D]``; an :class:`Episode` holds the observations, actions and rewards.
FeatureFn = Callable[["Episode"], Sequence[float]]
#: ``policy(obs [N, obs_dim] float32, w [N, D] float64) -> actions [N]`` (long).
PolicyFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True, eq=False)
class Episode:
    """One episode: ``observations`` ``[n + 1, obs_dim]``, ``actions`` ``[n]``, ``rewards`` ``[n, R]`` (the
    environment's reward per step, a vector for MO-Gymnasium, ``[n, 1]`` for a scalar one) and whether it
    ``terminated`` within the time limit."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool


def sum_of_rewards(episode: Episode) -> np.ndarray:
    """The default feature function: ``Phi = sum_t r_t`` ``[R]``."""
    return episode.rewards.sum(axis=0)


@dataclass(frozen=True, eq=False)
class EpisodeMap:
    """What a :class:`~credtorch.core.types.Trajectory` of an episode points to as its ``env``: the map's
    ``name`` and ``meta``, and ``state_labels``, the episode's observations rounded to 3 decimals (a
    trajectory's states are ``0..n``, indices into them)."""

    name: str
    meta: dict
    state_labels: list


class EpisodeRollouts:
    """Episodes of one environment as the scoring code reads rollouts (:class:`~credtorch.planning.base.
    Rollouts`): ``features`` ``[1, B, D]`` float64, ``length`` and ``reached_goal`` ``[1, B]``,
    ``trajectory(0, b)``, ``batch.mdps`` (the environment)."""

    def __init__(self, env: "RolloutEnvironment", episodes: list[Episode]) -> None:
        self.env = env
        self.episodes = episodes
        self.features = torch.stack([env.features_of(ep) for ep in episodes])[None]  # [1, B, D]
        self.length = torch.tensor([[len(ep.actions) for ep in episodes]])
        self.reached_goal = torch.tensor([[ep.terminated for ep in episodes]])
        self.batch = SimpleNamespace(mdps=[env], num_envs=1)

    def trajectory(self, e: int, b: int) -> Trajectory:
        ep = self.episodes[b]
        n = len(ep.actions)
        labels = [tuple(round(float(x), 3) for x in np.ravel(o)) for o in ep.observations]
        view = EpisodeMap(self.env.name, self.env.meta, labels)
        return Trajectory(tuple(range(n + 1)), tuple(int(a) for a in ep.actions), self.features[0, b].clone(),
                          bool(ep.terminated), view)

    def __repr__(self) -> str:
        lo, hi = int(self.length.min()), int(self.length.max())
        return (f"EpisodeRollouts({self.env.name} x {len(self.episodes)} episodes, {lo}-{hi} moves, "
                f"{int(self.reached_goal.sum())} terminate)")


@dataclass(eq=False)
class RolloutEnvironment:
    """A map that is run (module docstring). ``make()``: a fresh Gymnasium environment (with or without its
    TimeLimit wrapper; episodes are capped at ``time_limit`` moves here); ``feature_names``: the ``D``
    features; ``feature_fn``: ``Episode -> Phi [D]`` (default :func:`sum_of_rewards`); ``policy``: the
    weight-conditioned policy of MBP and CR, or ``None`` (RR only); ``reference_front`` ``[K, D]``: the
    environment's published front (undiscounted), for the metrics' record and :func:`credtorch.study.front.
    front_quality`."""

    name: str
    make: Callable[[], Any]
    feature_names: tuple[str, ...]
    time_limit: int
    feature_fn: FeatureFn = sum_of_rewards
    policy: PolicyFn | None = None
    reset_seed: int = 0
    reference_front: np.ndarray | None = None
    domain: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.time_limit < 1:
            raise CredError(f"{self.name}: the time limit must be at least 1 move, got {self.time_limit}")
        self.meta = {"domain": self.domain or self.name, "time_limit": int(self.time_limit), "rollout": True,
                     **self.meta}

    # -- the contract of :class:`credtorch.envs.base.Environment` ---------------------------------------
    # A rollout environment is its own map representation: ``to_mdp()`` returns it, and the loop, the
    # metrics and the methods dispatch on :attr:`is_rollout` (it is run, never compiled).
    is_rollout = True

    def to_mdp(self) -> "RolloutEnvironment":
        return self

    def with_model(self, model) -> "RolloutEnvironment":
        """Itself under the ``native`` model (the environment's own reward); any other model is a one-line
        :class:`CredError`."""
        name = getattr(model, "name", model)
        if name != "native":
            raise CredError(f"{self.name} is planned under its own reward (the native model), not {name!r}")
        return self

    def with_endpoints(self, start=None, goal=None) -> "RolloutEnvironment":
        if start is not None or goal is not None:
            raise CredError(f"{self.name} starts where its environment resets and ends where it terminates: "
                            "--start and --goal do not apply")
        return self

    @property
    def model(self):
        return MODELS["native"]

    @property
    def feature_dim(self) -> int:
        return len(self.feature_names)

    # -- episodes ----------------------------------------------------------------------------------------
    def _new(self):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                env = self.make()
        except CredError:
            raise
        except Exception as e:
            raise CredError(f"{self.name}: the environment could not be made ({reason(e)})") from None
        if not hasattr(env.action_space, "n"):
            raise CredError(f"{self.name}: its actions are not discrete (a rollout domain needs a discrete action "
                            "space)")
        return env

    def _pool(self) -> "EnvironmentPool":
        """Where this map's environments wait between :meth:`run` calls: its ``make``'s own pool where it has
        one (one pool shared by many maps, e.g. designed layouts), else the map's."""
        own = getattr(self.make, "pool", None)
        return own if own is not None else self.__dict__.setdefault("_idle", EnvironmentPool())

    def _take(self, n: int) -> list:
        """``n`` environments: idle ones first (every episode starts with ``reset(seed=reset_seed)``, which
        restores a deterministic environment's reset state, so a reused one runs as a fresh one does), then
        new ones. Making minecart costs about 35 ms (its mines build frozen scipy distributions), more than
        a whole greedy episode."""
        pool = self._pool()
        got = [env for env in (pool.pop() for _ in range(n)) if env is not None]
        if hasattr(self.make, "prepare"):
            for env in got:
                self.make.prepare(env)
        return got + [self._new() for _ in range(n - len(got))]

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_idle", None)  # live environments stay in their process
        return state

    def features_of(self, episode: Episode) -> torch.Tensor:
        """``Phi`` of an episode, checked: ``[D]`` float64, finite."""
        try:
            phi = np.asarray(self.feature_fn(episode), dtype=np.float64)
        except CredError:
            raise
        except Exception as e:
            raise CredError(f"{self.name}: the feature function failed ({reason(e)})") from None
        if phi.shape != (self.feature_dim,):
            raise CredError(f"{self.name}: the feature function returned shape {phi.shape}, expected "
                            f"({self.feature_dim},) (one per feature: {', '.join(self.feature_names)})")
        if not np.isfinite(phi).all():
            raise CredError(f"{self.name}: the feature function returned a non-finite value ({phi.tolist()})")
        return torch.from_numpy(phi)

    def run(self, actor: Callable[[np.ndarray, np.ndarray], np.ndarray], n: int) -> list[Episode]:
        """``n`` episodes in lock-step from the reset state, ``actor(obs [m, obs_dim], live [m] indices) ->
        actions [m]`` choosing the moves of the ``m`` live episodes; at most ``time_limit`` moves each."""
        made = self._take(n)
        obs = [[np.asarray(e.reset(seed=self.reset_seed)[0], dtype=np.float32)] for e in made]
        envs = [_without_bookkeeping(e) for e in made]  # the time limit is applied here
        acts: list[list[int]] = [[] for _ in range(n)]
        rews: list[list[np.ndarray]] = [[] for _ in range(n)]
        term = [False] * n
        live = list(range(n))
        for _ in range(self.time_limit):
            if not live:
                break
            a = np.asarray(actor(np.stack([obs[i][-1] for i in live]), np.asarray(live)), dtype=np.int64)
            still = []
            for i, ai in zip(live, a):
                o, r, terminated, truncated, _ = envs[i].step(int(ai))
                obs[i].append(np.asarray(o, dtype=np.float32))
                acts[i].append(int(ai))
                rews[i].append(np.atleast_1d(np.asarray(r, dtype=np.float64)))
                if terminated:
                    term[i] = True
                elif not truncated:
                    still.append(i)
            live = still
        self._pool().put(made)
        return [Episode(np.stack(obs[i]), np.asarray(acts[i], dtype=np.int64),
                        np.stack(rews[i]) if rews[i] else np.zeros((0, 1)), term[i]) for i in range(n)]

    def random_episodes(self, n: int, generator: torch.Generator) -> list[Episode]:
        """``n`` episodes of uniformly random actions drawn from ``generator``."""
        A = self.num_actions

        def actor(obs, live):
            return torch.randint(0, A, (len(live),), generator=generator).numpy()

        return self.run(actor, n)

    def policy_episodes(self, weights: torch.Tensor, epsilon: float = 0.0,
                        generator: torch.Generator | None = None) -> list[Episode]:
        """One episode per weight ``[B, D]`` of the environment's policy for it (epsilon-greedy with
        ``epsilon`` > 0, the random moves drawn from ``generator``)."""
        if self.policy is None:
            raise CredError(f"{self.name} has no policy for a weight (no meta-policy): only RR runs on it")
        w = torch.as_tensor(weights, dtype=torch.float64).reshape(-1, self.feature_dim)
        A = self.num_actions

        def actor(obs, live):
            a = self.policy(torch.from_numpy(obs), w[torch.from_numpy(live)])
            if epsilon > 0:
                u = torch.rand(len(live), generator=generator)
                r = torch.randint(0, A, (len(live),), generator=generator)
                a = torch.where(u < epsilon, r, a)
            return a.numpy()

        return self.run(actor, w.shape[0])

    @property
    def num_actions(self) -> int:
        if not hasattr(self, "_num_actions"):
            env = self._new()
            self._num_actions = int(env.action_space.n)
            env.close()
        return self._num_actions

    def check(self, generator: torch.Generator | None = None, episodes: int = 3,
              must_terminate: bool = False) -> "RolloutEnvironment":
        """Refuse (one-line :class:`CredError`) an environment that is not deterministic from its reset state,
        whose features are of the wrong shape or not finite, or (``must_terminate``) none of whose
        ``episodes`` random episodes terminates within the time limit. Returns ``self``."""
        gen = generator or torch.Generator().manual_seed(0)
        A = self.num_actions
        plan = torch.randint(0, A, (self.time_limit,), generator=gen).numpy()
        a, b = self._same_twice(plan)
        if len(a.actions) != len(b.actions) or not np.array_equal(a.rewards, b.rewards) \
                or not np.array_equal(a.observations, b.observations):
            raise CredError(f"{self.name}: one action sequence gave two different episodes (the environment is "
                            "stochastic from its reset state); rollout domains need a deterministic one")
        eps = self.random_episodes(episodes, gen)
        for ep in eps:
            self.features_of(ep)
        if must_terminate and not any(ep.terminated for ep in eps):
            raise CredError(f"{self.name}: none of {episodes} random episodes terminated within its time limit of "
                            f"{self.time_limit} moves (give it a longer limit, or a feature function that does "
                            "not need termination)")
        return self

    def _same_twice(self, plan: np.ndarray) -> list[Episode]:
        out = []
        for _ in range(2):
            step = {"t": 0}

            def actor(obs, live):
                a = plan[min(step["t"], len(plan) - 1)]
                step["t"] += 1
                return np.full(len(live), a)

            out += self.run(actor, 1)
        return out

    # -- the metrics ------------------------------------------------------------------------------------


class EnvironmentPool:
    """Made environments kept for reuse (at most ``limit``; the rest are closed when given back)."""

    def __init__(self, limit: int = 128) -> None:
        self.idle: list = []
        self.limit = limit

    def pop(self):
        """An idle environment, or ``None`` when there is none."""
        return self.idle.pop() if self.idle else None

    def put(self, envs: list) -> None:
        room = max(0, self.limit - len(self.idle))
        self.idle.extend(envs[:room])
        for e in envs[room:]:
            e.close()


def _without_bookkeeping(env):
    """``env`` without Gymnasium's outer bookkeeping wrappers (``TimeLimit``, ``OrderEnforcing``,
    ``PassiveEnvChecker``: the time limit is applied by :meth:`RolloutEnvironment.run`, and the other two only
    check), keeping every other wrapper a user put on it."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit  # lazy: optional package gymnasium

    while isinstance(env, (TimeLimit, OrderEnforcing, PassiveEnvChecker)):
        env = env.env
    return env


def register_gym_domain(name: str, make: Callable[[], Any], feature_names: Sequence[str],
                        feature_fn: FeatureFn = sum_of_rewards, *, time_limit: int | None = None,
                        policy: PolicyFn | None = None, reset_seed: int = 0, positive_weights: bool = False,
                        description: str = "", replace: bool = False):
    """Register any Gymnasium environment plus a feature function as the domain ``name`` (APReL's way in:
    an environment and ``feature_func(trajectory)``), after which ``load_environment(name)``, ``cred run
    --map name`` and ``cred experiment --domain name`` run on it: RR always, MBP and CR when ``policy`` (a
    policy for a weight, :data:`PolicyFn`) is given. ``make()``: a fresh environment; ``time_limit``: the
    most moves an episode runs (default: the environment's registered ``max_episode_steps``; one of the two
    is needed). The environment is checked once, on first load (:meth:`RolloutEnvironment.check`). Returns
    the :class:`~credtorch.envs.registry.Domain`."""
    names = tuple(str(n) for n in feature_names)
    if not names:
        raise CredError(f"domain {name!r}: give at least one feature name")

    def load() -> RolloutEnvironment:
        limit = time_limit
        if limit is None:
            probe = RolloutEnvironment(name, make, names, 1)._new()
            spec = getattr(probe, "spec", None)
            probe.close()
            limit = getattr(spec, "max_episode_steps", None)
            if not limit:
                raise CredError(f"domain {name!r}: the environment has no max_episode_steps; give a time_limit")
        env = RolloutEnvironment(name, make, names, int(limit), feature_fn, policy, reset_seed, domain=name)
        return env.check()

    return register_domain(name, load, model="native", positive_weights=positive_weights,
                           description=description or f"Gymnasium environment with features {', '.join(names)}",
                           replace=replace, methods=("rr", "mbp", "cr") if policy is not None else ("rr",))
