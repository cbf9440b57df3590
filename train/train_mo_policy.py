"""Train the weight-conditioned meta-policy of a continuous-state MO-Gymnasium environment by Envelope
Q-learning, and export it with its measured quality.

    python train/train_mo_policy.py                      # the shipped checkpoints/mo_policy/minecart-deterministic-v0
    python train/train_mo_policy.py --steps 2000 --out-dir /tmp/mop   # a tiny run

Training: :class:`credtorch.nn.lightning.envelope_module.EnvelopeQLearning` under a CPU
``lightning.Trainer`` (one environment step of every copy and one update per training step). Then the
quality against the environment's reference front (:func:`credtorch.envs.gym_rollout.front_quality`: the
share of 100 simplex weights whose undiscounted scalarised return is within 1 % of the front's best, and the
mean relative regret) is measured and written to ``config.json`` beside the state dict.
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import lightning as L
import torch

from credtorch.nn.lightning.envelope_module import EnvelopeConfig, EnvelopeQLearning
from credtorch.nn.mo_q_network import MOQConfig, save_mo_q

#: The shipped checkpoint's settings, per environment id.
DEFAULTS = {"minecart-deterministic-v0": {"steps": 100_000, "width": 128, "hidden": 3}}


def make(env_id: str):
    import gymnasium
    import mo_gymnasium  # noqa: F401  (registers the environments)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gymnasium.make(env_id)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="minecart-deterministic-v0", choices=tuple(DEFAULTS))
    p.add_argument("--steps", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out-dir", type=Path, help="default: checkpoints/mo_policy/<env>")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    d = DEFAULTS[a.env]
    steps = a.steps or d["steps"]
    out = a.out_dir or Path(__file__).resolve().parents[1] / "checkpoints" / "mo_policy" / a.env
    probe = make(a.env)
    net_cfg = MOQConfig(int(probe.observation_space.shape[0]), int(probe.action_space.n),
                        int(probe.unwrapped.reward_space.shape[0]), d["width"], d["hidden"], a.env)
    cfg = EnvelopeConfig(steps=steps, seed=a.seed)
    module = EnvelopeQLearning(lambda: make(a.env), net_cfg, cfg, verbose=True)
    warnings.filterwarnings("ignore", ".*does not have many workers.*")
    trainer = L.Trainer(max_steps=steps, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, deterministic=True)
    t0 = time.perf_counter()
    trainer.fit(module)
    seconds = time.perf_counter() - t0
    training = {**asdict(cfg), "seconds": round(seconds, 1), "episodes": len(module.episode_returns),
                "transitions": steps * cfg.num_envs, "updates": module.updates, "torch_threads": a.threads}
    save_mo_q(module.net, out, training=training)
    print(f"trained {steps} steps in {seconds:.0f} s ({len(module.episode_returns)} episodes); saved {out}", flush=True)
    from credtorch.envs.gym_rollout import front_quality, write_quality

    quality = front_quality(a.env, module.net)
    write_quality(out, quality)
    print(f"within 1 % of the front: {quality['share_within_1pct']:.0%} of {quality['weights']} weights; "
          f"mean regret {quality['mean_regret_pct']:.2f} %", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
