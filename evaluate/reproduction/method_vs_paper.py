"""One method against the paper's five in the same runs: information gain over queries 1-10 and the test-map
metrics at the final iteration (per group of test maps), paired by user, Holm over the five comparisons.

    python -m evaluate.reproduction --part method_vs_paper --method cr-walks \\
        --results results/fair/walks/gridworld/with_paper_methods/results.json

Each results file holds the method's runs and the paper methods' runs of the same users (``cred report
--results A B`` merges them). Prints one line per measure: the method's mean, and per paper method the mean
paired difference (method − other) with its Holm-corrected two-sided paired Wilcoxon p
(:func:`credtorch.study.stats.compare_with_reference`). Several results files (one per domain) print one
section each; ``--out FILE`` also writes the sections to ``FILE`` under a title.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def lines(results: dict, method: str) -> list[str]:
    """The measures' lines: information gain, then each one-signed Table I metric on each group of test maps
    (:func:`credtorch.study.report.data.map_groups`; a user's value is their mean over the group's maps)."""
    from credtorch.study import report, stats
    from credtorch.study.report.data import EITHER_SIGN, map_groups

    ms = report.methods(results)
    it = report.final_iteration(results)
    measures = [("info gain, queries 1-10", stats.log_matrix(results, ms, "info_gain", list(range(1, 11))))]
    groups = map_groups(results) or [("test maps", None, False)]
    measures += [(f"{report.TABLE_HEADERS[m]}, {title}", stats.user_matrix(results, ms, m, it, maps))
                 for title, maps, _ in groups for m in report.table_metrics(results) if m not in EITHER_SIGN]
    out = []
    for name, matrix in measures:
        c = stats.compare_with_reference(matrix, method)
        out.append(f"- {name}: {report.method_name(method)} {c.cis[method].mean:.4f}; "
                   + "; ".join(f"− {report.method_name(b)} {t.mean_diff:+.3f} (Holm p {t.p_holm:.2g})"
                               for b, t in c.pairwise.items()))
    return out


def main(argv: list[str] | None = None) -> int:
    from credtorch.study.pooling import read_results
    from credtorch.study.report import method_name

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", required=True, nargs="+", help="results files, one per domain")
    p.add_argument("--method", required=True)
    p.add_argument("--out", type=Path, help="also write the sections to this markdown file")
    args = p.parse_args(argv)
    sections = []
    for path in args.results:
        res = read_results(path)
        sections.append((res.get("domain", str(path)), lines(res, args.method)))
    if len(sections) == 1:
        print("\n".join(sections[0][1]))
    else:
        print("\n\n".join(f"## {d}\n\n" + "\n".join(ls) for d, ls in sections))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(f"# {method_name(args.method)} in full runs against the paper's methods\n\n"
                            + "\n\n".join(f"## {d}\n\n" + "\n".join(ls) for d, ls in sections) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
