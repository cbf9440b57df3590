"""Envelope Q-learning of the weight-conditioned Q-network (:mod:`credtorch.nn.mo_q_network`).

Yang, Sun and Narasimhan, "A Generalized Algorithm for Multi-Objective Reinforcement Learning and Policy
Adaptation" (NeurIPS 2019), Algorithm 1, as morl-baselines' ``Envelope`` implements it, with its settings for minecart. Each training step

1. moves each of ``num_envs`` copies of the environment one step, epsilon-greedily under its episode's
   weight ``w_e`` (drawn uniformly on the simplex, :func:`simplex_weights`, at each reset; epsilon decays
   linearly from 1 to ``final_epsilon`` over ``exploration_fraction`` of the steps), storing ``n_step``-step
   transitions ``(s_t, a_t, R, s_{t+k}, gamma^k)`` with ``R = sum_{j<k} gamma^j r_{t+j}`` (vector rewards
   ``[D]``), ``k = n_step`` or fewer where the episode ends, and the discount 0 after termination (a
   time-limit truncation is not terminal: its value is bootstrapped), as Rainbow's multi-step returns;
2. draws a minibatch of ``batch_size`` transitions (prioritised replay, Schaul et al. 2016, as morl-baselines'
   Envelope: ``P(i) ~ p_i^alpha`` with ``p_i`` the last scalarised TD error ``|w . (Q - y)|``, averaged over
   the sampled weights, a new transition taking the highest priority so far; no importance weights) and ``num_sample_w`` weights ``W`` from the simplex and
   pairs every transition with every weight ``w in W``; the envelope target is

       y(s, a, w) = R + gamma^k Q_target(s', a*, w*),
       (a*, w*)   = argmax_{a', w' in W} w . Q(s', a', w')

   (the online network picks, the target network evaluates: double Q-learning), a vector ``[D]``;
3. minimises ``(1 - lambda) |Q(s, a, w) - y|^2 / D + lambda (w . Q(s, a, w) - w . y)^2`` (the vector loss
   and the scalarised auxiliary loss; the homotopy ``lambda`` rises linearly from 0 to ``final_homotopy`` over
   ``homotopy_fraction`` of the steps)
   by Adam with the gradient norm clipped to ``max_grad_norm``; the target network copies the online one
   every ``target_update`` steps.

With ``init_net`` the training starts from a copy of that trained network (fine-tuning; ``initial_epsilon``
below 1 and ``reward_scale`` the network's own return scale). With ``fixed_weight`` every episode and every update uses that one weight (``W = {w}``): the target is
then double DQN's on the scalarised value, ``y = R + gamma^k Q_target(s', argmax_a' w .
Q(s', a', w), w)``, and the network is one RL policy for one weight, the per-sample training the meta-policy
replaces (:mod:`credtorch.study.mo_policy_bench`).

All randomness comes from one ``numpy.random.Generator`` seeded by ``seed`` (environment resets take
seeds from it) and one ``torch.Generator`` for the network's initialisation: the same seed gives the same
network on the same machine.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from typing import Callable

import lightning as L
import numpy as np
import torch
from torch.nn import functional as F

from credtorch.nn.mo_q_network import MOQConfig, WeightConditionedQ


@dataclass(frozen=True)
class EnvelopeConfig:
    """The training's settings (module docstring)."""

    steps: int = 60_000
    num_envs: int = 4
    gamma: float = 0.98
    lr: float = 3e-4
    batch_size: int = 64
    num_sample_w: int = 4
    buffer_size: int = 200_000
    learning_starts: int = 500
    final_epsilon: float = 0.05
    exploration_fraction: float = 0.5
    final_homotopy: float = 1.0
    homotopy_fraction: float = 0.1
    target_update: int = 1000
    max_grad_norm: float = 0.1
    n_step: int = 10
    per: bool = True
    per_alpha: float = 0.6
    per_eps: float = 1e-6
    seed: int = 0
    fixed_weight: tuple[float, ...] | None = None
    #: Epsilon at the first step (it decays linearly to ``final_epsilon``): 1 from scratch; a fine-tuning of a
    #: trained network starts lower.
    initial_epsilon: float = 1.0
    #: Each reward is multiplied by this before it is stored (a network distilled from returns divided by
    #: the time limit is fine-tuned on the same scale).
    reward_scale: float = 1.0


def simplex_weights(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    """``n`` weights uniform on the probability simplex in ``R^d`` (Dirichlet(1, ..., 1)). ``[n, d]``."""
    return rng.dirichlet(np.ones(d), size=n).astype(np.float32)


class EnvelopeQLearning(L.LightningModule):
    """Trains a :class:`WeightConditionedQ` on environments made by ``make_env()`` (Gymnasium environments
    with a vector reward of ``D`` components and a discrete action space). Manual optimisation: each
    training step is one environment step of every copy and one update (module docstring)."""

    def __init__(self, make_env: Callable[[], object], net_config: MOQConfig,
                 config: EnvelopeConfig = EnvelopeConfig(), verbose: bool = False,
                 init_net: WeightConditionedQ | None = None) -> None:
        super().__init__()
        self.verbose = verbose
        self.automatic_optimization = False
        self.config = config
        gen = torch.Generator().manual_seed(config.seed)
        if init_net is not None:  # fine-tuning: a copy of a trained network is trained on
            self.net = copy.deepcopy(init_net).train().requires_grad_(True)
        else:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=gen)))
                self.net = WeightConditionedQ(net_config)
        self.target = copy.deepcopy(self.net).requires_grad_(False)
        self.rng = np.random.default_rng(config.seed)
        self.envs = [make_env() for _ in range(config.num_envs)]
        d, n = net_config.reward_dim, config.buffer_size
        self.obs_buf = np.zeros((n, net_config.obs_dim), np.float32)
        self.next_buf = np.zeros((n, net_config.obs_dim), np.float32)
        self.act_buf = np.zeros(n, np.int64)
        self.rew_buf = np.zeros((n, d), np.float32)
        self.disc_buf = np.zeros(n, np.float32)  # the discount of the next state's value: gamma^k, 0 at the end
        self.priority = np.zeros(n, np.float64)  # p_i^alpha of prioritised replay
        self.max_priority = 1.0
        self.size = self.pos = 0
        self.obs = np.stack([self._reset(e) for e in self.envs]).astype(np.float32)
        self.w = self._episode_weights(config.num_envs)
        self.episode_returns: list[np.ndarray] = []  # vector returns of finished episodes
        self._ret = np.zeros((config.num_envs, d))
        self._pending: list[list] = [[] for _ in range(config.num_envs)]  # the last n_step moves per copy
        self.updates = 0

    def _episode_weights(self, n: int) -> np.ndarray:
        d = self.rew_buf.shape[1]
        if self.config.fixed_weight is not None:
            return np.tile(np.asarray(self.config.fixed_weight, np.float32), (n, 1))
        return simplex_weights(self.rng, n, d)

    def _reset(self, env) -> np.ndarray:
        obs, _ = env.reset(seed=int(self.rng.integers(2**31 - 1)))
        return obs

    def configure_optimizers(self):
        return torch.optim.Adam(self.net.parameters(), lr=self.config.lr)

    def epsilon(self) -> float:
        c = self.config
        frac = min(1.0, self.global_step / max(1.0, c.exploration_fraction * c.steps))
        return c.initial_epsilon + frac * (c.final_epsilon - c.initial_epsilon)

    def homotopy(self) -> float:
        c = self.config
        return c.final_homotopy * min(1.0, self.global_step / max(1.0, c.homotopy_fraction * c.steps))

    def _collect(self) -> None:
        c = self.config
        greedy = self.net.act(torch.from_numpy(self.obs), torch.from_numpy(self.w)).numpy()
        explore = self.rng.random(c.num_envs) < self.epsilon()
        actions = np.where(explore, self.rng.integers(0, self.net.config.num_actions, c.num_envs), greedy)
        for e, env in enumerate(self.envs):
            nxt, r, terminated, truncated, _ = env.step(int(actions[e]))
            pending = self._pending[e]
            pending.append((self.obs[e].copy(), int(actions[e]), np.asarray(r, np.float32)))
            if terminated or truncated:  # every pending start gets its return to the end
                while pending:
                    self._store(pending, nxt, 0.0 if terminated else 1.0)
                    pending.pop(0)
            elif len(pending) == c.n_step:
                self._store(pending, nxt, 1.0)
                pending.pop(0)
            self._ret[e] += r
            if terminated or truncated:
                self.episode_returns.append(self._ret[e].copy())
                self._ret[e] = 0.0
                nxt = self._reset(env)
                self.w[e] = self._episode_weights(1)[0]
            self.obs[e] = nxt

    def _store(self, pending: list, nxt: np.ndarray, live: float) -> None:
        """Store the n-step transition of ``pending[0]``: ``R = sum_k gamma^k r_k`` over ``pending``, the
        state after the last, and the discount ``gamma^len(pending) * live`` of its value."""
        c = self.config
        g = c.gamma ** np.arange(len(pending))
        i = self.pos
        self.obs_buf[i], self.act_buf[i] = pending[0][0], pending[0][1]
        self.rew_buf[i] = c.reward_scale * (g[:, None] * np.stack([p[2] for p in pending])).sum(0)
        self.next_buf[i], self.disc_buf[i] = nxt, live * c.gamma ** len(pending)
        self.priority[i] = self.max_priority  # a new transition: the highest priority so far
        self.pos = (self.pos + 1) % c.buffer_size
        self.size = min(self.size + 1, c.buffer_size)

    def envelope_loss(self, obs, actions, rewards, next_obs, discounts, weights, return_td: bool = False):
        """The loss of step 3 for transitions ``obs [n, obs_dim]``, ``actions [n]``, (n-step) ``rewards [n, D]``,
        ``next_obs``, ``discounts [n]`` (of the next state's value: ``gamma^k``, 0 after termination) paired with each of ``weights`` ``[m, D]`` (``n m`` terms, weight-major); with
        ``return_td``, also the scalarised TD errors ``w . (Q - y)`` ``[m n]``."""
        n, m = obs.shape[0], weights.shape[0]
        w = weights.repeat_interleave(n, 0)  # [m n, D]: weight-major
        o, a, r = obs.repeat(m, 1), actions.repeat(m), rewards.repeat(m, 1)
        o2, disc = next_obs.repeat(m, 1), discounts.repeat(m)
        with torch.no_grad():
            N = o2.shape[0]
            W = weights.repeat(N, 1)  # [N m, D]: every next state with every sampled weight
            o2m = o2.repeat_interleave(m, 0)
            q_next = self.net(o2m, W).view(N, m, -1, w.shape[1])  # [N, m, A, D]
            scal = torch.einsum("nd,nwad->nwa", w, q_next)
            best_a = scal.max(dim=2)  # over actions: values [N, m], indices [N, m]
            best_w = best_a.values.argmax(dim=1)  # [N]
            a_star = best_a.indices.gather(1, best_w[:, None]).squeeze(1)  # [N]
            q_t = self.target(o2m, W).view(N, m, -1, w.shape[1])
            target_next = q_t[torch.arange(N), best_w, a_star]  # [N, D]
            y = r + disc[:, None] * target_next
        q = self.net(o, w)[torch.arange(o.shape[0]), a]  # [N, D]
        lam = self.homotopy()
        vector = F.mse_loss(q, y)
        scalar = F.mse_loss((q * w).sum(1), (y * w).sum(1))
        loss = (1.0 - lam) * vector + lam * scalar
        return (loss, ((q - y) * w).sum(1)) if return_td else loss

    def training_step(self, batch, batch_idx):
        c = self.config
        self._collect()
        if self.size < max(c.learning_starts, c.batch_size):
            return None
        if c.per:
            p = self.priority[:self.size]
            idx = self.rng.choice(self.size, c.batch_size, p=p / p.sum())
        else:
            idx = self.rng.integers(0, self.size, c.batch_size)
        t = lambda x: torch.from_numpy(x[idx])  # noqa: E731
        weights = torch.from_numpy(self._episode_weights(1 if c.fixed_weight is not None else c.num_sample_w))
        loss, td = self.envelope_loss(t(self.obs_buf), t(self.act_buf), t(self.rew_buf), t(self.next_buf),
                                      t(self.disc_buf), weights, return_td=True)
        opt = self.optimizers()
        opt.zero_grad()
        self.manual_backward(loss)
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), c.max_grad_norm)
        opt.step()
        if c.per:  # the scalarised TD error, averaged over the sampled weights
            new = (td.detach().abs().view(-1, len(idx)).mean(0).double().numpy() + c.per_eps) ** c.per_alpha
            self.priority[idx] = new
            self.max_priority = max(self.max_priority, float(new.max()))
        self.updates += 1
        if self.updates % c.target_update == 0:
            self.target.load_state_dict(self.net.state_dict())
        self.last_loss = float(loss.detach())
        if self.verbose and self.updates % 2_000 == 0:
            recent = np.mean(self.episode_returns[-50:], axis=0) if self.episode_returns else []
            print(f"step {self.global_step}: {len(self.episode_returns)} episodes, loss {self.last_loss:.4g}, "
                  f"epsilon {self.epsilon():.2f}, mean return of the last 50 {np.round(recent, 3).tolist()}",
                  flush=True)
        return None

    def train_dataloader(self):
        return torch.utils.data.DataLoader(range(self.config.steps), batch_size=None)

    def settings(self) -> dict:
        return asdict(self.config)
