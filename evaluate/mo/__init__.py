"""MO: the multi-objective environments of MO-Gymnasium as preference-learning domains. The experiment per
environment (minecart's also with design of its mines' yields, ``results/mo/minecart-design/``), minecart's
and mountain car's meta-policies beside search, random episodes and morl-baselines on
the 100 quality weights, and minecart's meta-policy against per-weight RL. Writes ``results/mo/<env>/``.

    python -m evaluate.mo          # every step below (needs mo-gymnasium)
    python -m evaluate.mo --list   # the steps, nothing run

Parts and what they make (docs/environments.md has the tables):

- ``front``: ``front_table.md`` / ``.json``, the served policy beside search, random episodes and (minecart)
  morl-baselines' agents, and the seconds to serve 20 counterfactual weights;
- ``policy_vs_rl``: ``per_weight.md`` / ``.json``, a policy trained for each of a few weights against the
  meta-policy;
- ``fine_tuning``: ``fine_tuning.md`` / ``.json``, mountain car's network fine-tuned for weights it misses,
  beside per-weight RL from scratch;
- ``reference_baselines``: ``baselines.json``, morl-baselines' Envelope and GPI-LS on minecart, run in a
  virtual environment of their own (the module's docstring), so not a step here.
"""

from evaluate._study import Study, cred, part

_OUT = "results/mo"

STUDY = Study(
    name="mo",
    summary="MO-Gymnasium environments: the experiment, the served policies' fronts, per-weight RL",
    folder=f"{_OUT}/",
    parts={"front": "front", "policy_vs_rl": "policy_vs_rl", "fine_tuning": "fine_tuning",
           "reference_baselines": "reference_baselines"},
    steps=(
        cred("experiment", "--domain", "mo:deep-sea-treasure-v0", "--users", "5", "--iterations", "15", "--seed", "0",
             "--workers", "1", "--out", f"{_OUT}/deep-sea-treasure-v0"),
        cred("experiment", "--domain", "mo:fruit-tree-v0", "--users", "5", "--iterations", "15", "--seed", "0",
             "--methods", "rr", "mbp", "cr", "--workers", "2", "--out", f"{_OUT}/fruit-tree-v0"),
        cred("experiment", "--domain", "mo:fruit-tree-v0", "--seeds", "0", "1", "2", "--users", "10", "--iterations",
             "15", "--methods", "rr", "mbp", "cr", "--workers", "2", "--out", f"{_OUT}/fruit-tree-v0/users30"),
        cred("experiment", "--domain", "mo:minecart-deterministic-v0", "--users", "5", "--iterations", "10", "--seed",
             "0", "--methods", "rr", "mbp", "cr", "--out", f"{_OUT}/minecart-deterministic-v0"),
        cred("experiment", "--domain", "mo:minecart-deterministic-v0", "--seeds", "0", "1", "2", "--users", "10",
             "--iterations", "30", "--workers", "2", "--out", f"{_OUT}/minecart-design"),
        part("front", "--out", f"{_OUT}/minecart-deterministic-v0"),
        part("policy_vs_rl", "--out", f"{_OUT}/minecart-deterministic-v0", "--weights", "2", "--steps", "15000"),
        cred("experiment", "--domain", "mo:mo-mountaincar-v0", "--users", "5", "--iterations", "10", "--seed", "0",
             "--methods", "rr", "mbp", "cr", "--out", f"{_OUT}/mo-mountaincar-v0"),
        cred("experiment", "--domain", "mo:mo-mountaincar-v0", "--seeds", "0", "1", "2", "--users", "10",
             "--iterations", "10", "--methods", "rr", "mbp", "cr", "--workers", "2",
             "--out", f"{_OUT}/mo-mountaincar-v0/users30"),
        part("front", "--env", "mo-mountaincar-v0", "--out", f"{_OUT}/mo-mountaincar-v0"),
        part("fine_tuning", "--out", f"{_OUT}/mo-mountaincar-v0"),
    ),
    notes=("reference_baselines (morl-baselines' agents, results/mo/minecart-deterministic-v0/baselines.json) runs "
           "in its own virtual environment: python -m evaluate.mo --part reference_baselines --seconds 900 --out "
           "results/mo/minecart-deterministic-v0/baselines.json (the module's docstring); front reads it.",),
)
