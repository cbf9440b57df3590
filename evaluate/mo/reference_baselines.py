"""morl-baselines' Envelope and GPI-LS on minecart-deterministic-v0, trained for a fixed wall-clock budget and
evaluated on the quality weights: the field's own implementations beside credtorch's meta-policy.

Run in a separate environment that has morl-baselines (it is not a dependency of credtorch: it brings
wandb, cvxpy and its own pins), from the repository root:

    python3 -m venv /tmp/morlenv && . /tmp/morlenv/bin/activate
    pip install torch==2.13.0 && pip install morl-baselines==1.3.0
    python -m evaluate.mo --part reference_baselines --seconds 900 --out results/mo/minecart-deterministic-v0/baselines.json

Each agent is built with the settings of morl-baselines' own minecart examples (network 4 x 256, gamma
0.98; Envelope: one gradient update a step, epsilon 1 -> 0.05 over 50,000 steps, homotopy over 10,000;
GPI-LS: GPI-PD without its model (``dyna=False``, ``gpi_pd=False``), prioritised replay, 20 gradient
updates a step, 10,000 steps per linear-support iteration) and trained by the library's own ``train`` on one
torch thread until ``--seconds`` have passed (the environment then stops the run). Then every agent's
greedy episode (its ``eval(obs, w)``; for GPI-LS, GPI over its weight support) is run in MO-Gymnasium for
each of the 100 quality weights (:func:`credtorch.study.front.random_simplex`), and the features, the
steps and the seconds are written to ``--out``. ``cred bench --mo-front`` prints them beside credtorch's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


class Budget(Exception):
    pass


def _make(deadline=None):
    import gymnasium
    import mo_gymnasium  # noqa: F401

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gymnasium.make("minecart-deterministic-v0")
    if deadline is None:
        return env

    class Timed(gymnasium.Wrapper):
        steps = 0

        def step(self, a):
            if time.perf_counter() > deadline:
                raise Budget
            Timed.steps += 1
            return self.env.step(a)

    return Timed(env)


def evaluate(agent, W) -> dict:
    env = _make()
    phi, term, moves = [], [], []
    for w in W:
        obs, _ = env.reset(seed=0)
        total, done, n = np.zeros(3), False, 0
        while not done:
            obs, r, terminated, truncated, _ = env.step(int(agent.eval(obs, w.astype(np.float32))))
            total += r
            n += 1
            done = terminated or truncated
        phi.append(total.tolist())
        term.append(bool(terminated))
        moves.append(n)
    return {"phi": phi, "terminated": term, "moves": moves}


def run(name: str, seconds: float, W, seed: int) -> dict:
    import torch

    torch.set_num_threads(1)
    deadline = time.perf_counter() + seconds
    env = _make(deadline)
    eval_env = _make()
    ref = np.array([-1.0, -1.0, -200.0])
    if name == "envelope":
        from morl_baselines.multi_policy.envelope.envelope import Envelope

        agent = Envelope(env, max_grad_norm=0.1, learning_rate=3e-4, gamma=0.98, batch_size=64,
                         net_arch=[256, 256, 256, 256], buffer_size=int(2e6), initial_epsilon=1.0,
                         final_epsilon=0.05, epsilon_decay_steps=50000, initial_homotopy_lambda=0.0,
                         final_homotopy_lambda=1.0, homotopy_decay_steps=10000, learning_starts=100,
                         envelope=True, gradient_updates=1, target_net_update_freq=1000, tau=1, log=False,
                         seed=seed)
        train = lambda: agent.train(total_timesteps=10**9, eval_env=eval_env, ref_point=ref,  # noqa: E731
                                    eval_freq=10**9)
    else:
        from morl_baselines.multi_policy.gpi_pd.gpi_pd import GPIPD

        agent = GPIPD(env, num_nets=2, max_grad_norm=None, learning_rate=3e-4, gamma=0.98, batch_size=128,
                      net_arch=[256, 256, 256, 256], buffer_size=int(2e5), initial_epsilon=1.0,
                      final_epsilon=0.05, epsilon_decay_steps=50000, learning_starts=100, alpha_per=0.6,
                      min_priority=0.01, per=True, gpi_pd=False, use_gpi=True, gradient_updates=20,
                      target_net_update_freq=200, tau=1, dyna=False, log=False, seed=seed)
        train = lambda: agent.train(total_timesteps=10**9, eval_env=eval_env, ref_point=ref,  # noqa: E731
                                    timesteps_per_iter=10000, weight_selection_algo="gpi-ls",
                                    eval_freq=10**9, eval_mo_freq=10**9, checkpoints=False)
    t0 = time.perf_counter()
    try:
        train()
    except Budget:
        pass
    took = time.perf_counter() - t0
    steps = type(env).steps
    t1 = time.perf_counter()
    out = evaluate(agent, W)
    print(f"{name}: {steps} steps in {took:.0f} s; evaluated in {time.perf_counter() - t1:.1f} s", flush=True)
    return {"steps": int(steps), "train_seconds": round(took, 1), **out}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=900.0, help="wall-clock training budget per agent")
    p.add_argument("--agents", nargs="+", default=["envelope", "gpi-ls"], choices=["envelope", "gpi-ls"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    from credtorch.study.front import random_simplex

    W = random_simplex(100, 3)
    doc = {"env_id": "minecart-deterministic-v0", "budget_seconds": a.seconds, "seed": a.seed, "torch_threads": 1,
           "library": "morl-baselines " + __import__("importlib.metadata").metadata.version("morl-baselines"),
           "agents": {}}
    if a.out.exists():
        doc["agents"] = json.loads(a.out.read_text()).get("agents", {})
    for name in a.agents:
        doc["agents"][name] = run(name, a.seconds, W, a.seed)
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
