"""Mutation check: do the tests catch wrong formulas?

Run by hand, not in CI (it copies the repository once per mutant and runs pytest in each copy; about ten
minutes on two busy cores)::

    python -m evaluate.mutation                  # all mutants, writes results/mutation_check.md
    python -m evaluate.mutation --part check 3 7 # only mutants 3 and 7 (1-based), prints, writes nothing

Each mutant is one deliberate mistake: ``(file, exact old snippet, new snippet, description)``. For each,
the repository is copied to a temporary folder (without ``.venv``, ``.git``, ``results*``, caches), the
snippet is replaced in the copy (it must occur exactly once), and two groups of tests run there with
``python -m pytest -q -x -p no:cacheprovider`` (``cwd`` and ``PYTHONPATH`` the copy, so the copy's
``credtorch`` is imported, not the editable install):

- ``existing``: the tests that cover these modules (:data:`EXISTING`);
- ``formulas``: ``tests/test_formulas.py``, written to kill what ``existing`` lets through.

A mutant is killed when a group fails; the table names the first failing test of each group. Two
controls come first: the unmutated copy must pass both groups and must import ``credtorch`` from the
copy, and a mutant that breaks the import must be killed by both (else the check is testing the
installed package, not the mutated copy).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXISTING = ["tests/test_information.py", "tests/test_belief.py", "tests/test_domains.py",
            "tests/test_planning.py", "tests/test_queries.py"]
FORMULAS = ["tests/test_formulas.py"]
IGNORE = shutil.ignore_patterns(".venv", "results*", ".git", "__pycache__", "*.egg-info", ".pytest_cache")


@dataclass(frozen=True)
class Mutant:
    file: str
    old: str
    new: str
    description: str


M, Q, P = "credtorch/core/metrics.py", "credtorch/queries", "credtorch/planning"
MUTANTS: list[Mutant] = [
    # -- the metrics
    Mutant(M, "diff = 100.0 * (R_est - R_gt) / R_gt.abs().clamp_min(1e-9)",
           "diff = 100.0 * (R_est - R_gt) / R_est.abs().clamp_min(1e-9)",
           "reward difference divided by |R_est| instead of |R_gt|"),
    Mutant(M, "jac = inter / union", "jac = inter / vis[1:].sum(1).double()",
           "Jaccard as |V_est & V_gt| / |V_est|"),
    Mutant(M, "q = policy.q_values()[0]", "q = policy.q_values(1)[0]",
           "policy accuracy judged with 1 step left instead of the full horizon"),
    Mutant(f"{Q}/mean_belief_policy.py", "EpsilonGreedy(self.planner.plan(batch, w), self.config.epsilon, rng)",
           "EpsilonGreedy(self.planner.plan(batch, w), 0.0, rng)", "MBP with epsilon forced to 0"),
    # -- likelihood and users
    Mutant("credtorch/belief/likelihood.py", "logits = psi.to(w.dtype) @ w.T", "logits = -(psi.to(w.dtype) @ w.T)",
           "likelihood: sign of psi flipped"),
    Mutant("credtorch/belief/likelihood.py", "else logits / self.temperature", "else logits * self.temperature",
           "likelihood: logits multiplied by the temperature instead of divided"),
    Mutant("credtorch/belief/likelihood.py", "return 1 if float(torch.rand((), generator=generator, "
           "dtype=torch.float64)) < p else -1", "return -1 if float(torch.rand((), generator=generator, "
           "dtype=torch.float64)) < p else 1", "sampled answer: +1 with probability 1 - p"),
    Mutant("credtorch/core/users.py", "return Answer(self.likelihood.sample_answer(query.psi, self.true_w, "
           "self.generator))", "return Answer(-self.likelihood.sample_answer(query.psi, self.true_w, "
           "self.generator))", "simulated user: answer sign flipped"),
    Mutant("credtorch/core/users.py", "centres = km.cluster_centers_", "centres = pts[:num_users]",
           "ground-truth users: the first candidates instead of the K-Means centres"),
    # -- information gain
    Mutant(f"{Q}/information.py", "return (marginal - cond).clamp(0.0, LOG2)",
           "return (cond - marginal).clamp(0.0, LOG2)", "information gain: marginal and conditional swapped"),
    Mutant(f"{Q}/information.py", "cond = (sp.sum(1) - torch.linalg.vecdot(p, logits)) / n",
           "cond = (sp.sum(1) - torch.linalg.vecdot(p, logits))", "information gain: conditional entropy without /n"),
    Mutant(f"{Q}/information.py", "sp = F.softplus(logits)  #", "sp = F.softplus(-logits)  #",
           "information gain: softplus(-l) (= -log p) for -log(1 - p)"),
    Mutant(f"{Q}/information.py", "p = torch.exp(logits - sp)", "p = F.softplus(logits)",
           "information gain: softplus instead of sigmoid for p"),
    # -- counterfactual selection and pair choice
    Mutant(f"{Q}/counterfactual.py", "k = int(torch.argmin(closest))", "k = int(torch.argmax(closest))",
           "most_diverse picks the max instead of the min of the closest similarity"),
    Mutant(f"{Q}/counterfactual.py", "closest = torch.maximum(closest, sim[k])",
           "closest = torch.minimum(closest, sim[k])", "most_diverse: min instead of max similarity to the chosen set"),
    Mutant(f"{Q}/counterfactual.py", "return w[most_diverse(w, self.config.num_diverse)]",
           "return w[: self.config.num_diverse]", "CR keeps the first M draws instead of the M most diverse"),
    Mutant(f"{Q}/base.py", "k = int(best[e])", "k = int(best[0])",
           "every environment asks the pair index that is best in environment 0"),
    Mutant(f"{Q}/base.py", "i, j = int(pairs[k, 0]), int(pairs[k, 1])", "i, j = divmod(k, B)",
           "pair index decoded as a B x B matrix index instead of the i < j list"),
    # -- environment design
    Mutant(f"{Q}/design.py", "(Y.view(-1) >= Y.max() - TIE_ATOL).to(torch.int8).argmax()",
           "(Y.view(-1) >= Y.max() - TIE_ATOL).to(torch.int8).argmin()",
           "ED returns an environment that is not the best of the trace (argmax -> argmin)"),
    Mutant(f"{Q}/design.py", "(Y.view(-1) >= Y.max() - TIE_ATOL)", "(Y.view(-1) >= Y.min() - TIE_ATOL)",
           "ED returns the first environment (threshold at the min of the trace)"),
    Mutant(f"{Q}/design.py", "envs = self.space.environments(lo + x * (hi - lo))",
           "envs = self.space.environments(lo + x * hi)", "ED maps the unit box to the wrong bounds"),
    # -- belief / MCMC
    Mutant("credtorch/belief/mcmc.py", "acc = log_u < lp_prop - lp", "acc = log_u < lp - lp_prop",
           "Metropolis acceptance ratio inverted"),
    # -- the planning model
    Mutant("credtorch/envs/mdp.py", "/ ((1.0 - g) * g ** horizon) + 1.0", "/ (1.0 - g) + 1.0",
           "discounted goal reward without the gamma^T factor"),
    Mutant("credtorch/envs/mdp.py", "return (model.step_cost + 1.0) * c_max * e + 1.0",
           "return model.step_cost * c_max * e + 1.0", "route-cost goal reward kappa c_max e + 1"),
    Mutant("credtorch/envs/mdp.py", 'object.__setattr__(self, "move_cost", m.step_cost * floored)',
           'object.__setattr__(self, "move_cost", 0.0 * floored)', "step_cost not applied (no move cost)"),
    Mutant(f"{P}/base.py", "bonus = batch.goal_bonus.view(-1, 1, 1) * to_goal - batch.move_cost.transpose(1, 2)",
           "bonus = batch.goal_bonus.view(-1, 1, 1) * to_goal", "planner rewards without the move cost"),
    Mutant(f"{P}/base.py", "disc = batch.model.discount ** torch.arange(T, dtype=torch.float64)",
           "disc = torch.ones(T, dtype=torch.float64)", "route_returns ignores the discount"),
]
#: The control that must be killed: a mutant that breaks ``import credtorch.core.metrics``.
IMPORT_BREAKER = Mutant(M, "from __future__ import annotations\n",
                        "from __future__ import annotations\nimport credtorch_no_such_module  # noqa\n",
                        "control: the copy's credtorch cannot be imported")


def make_copy(mutant: Mutant | None) -> Path:
    tmp = Path(tempfile.mkdtemp(prefix="cred_mutant_"))
    dst = tmp / "repo"
    shutil.copytree(ROOT, dst, ignore=IGNORE)
    if mutant is not None:
        path = dst / mutant.file
        text = path.read_text()
        n = text.count(mutant.old)
        assert n == 1, f"{mutant.file}: the snippet occurs {n} times: {mutant.old!r}"
        path.write_text(text.replace(mutant.old, mutant.new))
    return dst


def env_for(copy: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def run_tests(copy: Path, files: list[str]) -> tuple[bool, str, float]:
    """``(passed, first failing test or "", seconds)``."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-rfE", *files],
                          cwd=copy, env=env_for(copy), capture_output=True, text=True, timeout=900)
    dt = time.perf_counter() - t0
    if proc.returncode == 0:
        return True, "", dt
    out = proc.stdout + proc.stderr
    m = re.search(r"^(?:FAILED|ERROR) (\S+)", out, re.M)
    if m:
        return False, m.group(1), dt
    return False, f"pytest exit {proc.returncode}", dt


def imported_from(copy: Path) -> str:
    proc = subprocess.run([sys.executable, "-c", "import credtorch; print(credtorch.__file__)"], cwd=copy,
                          env=env_for(copy), capture_output=True, text=True)
    return proc.stdout.strip()


def check(mutant: Mutant | None) -> dict:
    copy = make_copy(mutant)
    try:
        ok_e, who_e, t_e = run_tests(copy, EXISTING)
        ok_f, who_f, t_f = run_tests(copy, FORMULAS)
        where = imported_from(copy) if mutant is None else ""
    finally:
        shutil.rmtree(copy.parent, ignore_errors=True)
    return {"existing": who_e if not ok_e else None, "formulas": who_f if not ok_f else None,
            "seconds": t_e + t_f, "imported_from": where, "copy": str(copy)}


def main(argv: list[str]) -> int:
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    if not all(a.isdigit() and 1 <= int(a) <= len(MUTANTS) for a in argv):
        print(f"mutation check: the arguments are mutant numbers, 1..{len(MUTANTS)}", file=sys.stderr)
        return 2
    chosen = [int(a) for a in argv]
    mutants = [MUTANTS[i - 1] for i in chosen] if chosen else MUTANTS
    t0 = time.perf_counter()
    base = check(None)
    assert base["existing"] is None and base["formulas"] is None, f"the unmutated copy fails: {base}"
    assert base["imported_from"].startswith(base["copy"]), \
        f"the copy imports credtorch from {base['imported_from']}, not from itself"
    print(f"baseline passes; credtorch imported from the copy ({base['seconds']:.0f} s)", flush=True)
    ctrl = check(IMPORT_BREAKER)
    assert ctrl["existing"] and ctrl["formulas"], f"the import-breaking control survived: {ctrl}"
    print(f"import-breaking control killed: {ctrl['existing']} / {ctrl['formulas']}", flush=True)
    rows = []
    for k, mu in enumerate(mutants, 1):
        r = check(mu)
        rows.append((mu, r))
        print(f"{k:2d} {mu.description}: existing={r['existing'] or 'survived'} "
              f"formulas={r['formulas'] or 'survived'} ({r['seconds']:.0f} s)", flush=True)
    if chosen:
        return 0
    cell = lambda x: f"`{x}`" if x else "**survived**"  # noqa: E731
    lines = [
        "# Mutation check", "",
        "Written by `python -m evaluate.mutation` (run by hand, not in CI). Each mutant is one deliberate",
        "mistake applied to a copy of the repository; a test group *kills* it when one of its tests fails",
        "(the first failing test is named; `-x` stops there).", "",
        f"- existing: {', '.join('`' + f + '`' for f in EXISTING)}",
        f"- formulas: {', '.join('`' + f + '`' for f in FORMULAS)}", "",
        "Controls: the unmutated copy passes both groups and imports `credtorch` from the copy; the",
        f"import-breaking mutant is killed by both (`{ctrl['existing']}`, `{ctrl['formulas']}`).", "",
        "| # | mutant | file | existing tests | tests/test_formulas.py |",
        "|---|---|---|---|---|",
    ]
    for k, (mu, r) in enumerate(rows, 1):
        desc = mu.description.replace("|", "\\|")  # a literal | would end the table cell
        lines.append(f"| {k} | {desc} | `{mu.file}` | {cell(r['existing'])} | {cell(r['formulas'])} |")
    killed = sum(1 for _, r in rows if r["existing"] or r["formulas"])
    lines += ["", f"{killed} of {len(rows)} mutants killed; "
              f"{sum(1 for _, r in rows if r['existing'])} by the existing tests, "
              f"{sum(1 for _, r in rows if r['formulas'])} by `tests/test_formulas.py`. "
              f"Total time {time.perf_counter() - t0:.0f} s.", ""]
    out = ROOT / "results" / "mutation_check.md"
    out.write_text("\n".join(lines))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
