"""Compare the targets of two benchmark runs (two ``summary.json`` files of ``run_all.py``), and the
outcomes of two stress-suite runs.

    python benchmarks/compare_results.py BEFORE_DIR AFTER_DIR [--out PATH_STEM] [--renamed OLD=NEW ...]
    python benchmarks/compare_results.py --stress BEFORE.json AFTER.json [--out PATH_STEM]

Each directory holds a ``summary.json`` (and the per-benchmark JSON files next to it), e.g. the
results of ``run_all.py --quick`` on two versions of the code, run one after the other on the same
idle machine. Writes ``PATH_STEM.json`` (every numeric target: before, after, after/before) and
``PATH_STEM.png`` (the ratios), and prints a Markdown table. ``--renamed`` pairs a benchmark with its
earlier name. With ``--stress``, two ``stress_suite.json`` files (``benchmarks/stress_suite.py``) are
compared run by run: every field but the wall time, equal to 1e-9 relative (``PATH_STEM.json``:
the differing fields and the totals of steps, Newton iterations and cut-backs).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any


def numeric_targets(summary: dict[str, Any]) -> dict[tuple[str, str], float]:
    """(benchmark, target name) -> measured value, for the targets measured as one number."""
    out = {}
    for t in summary["targets"]:
        m = t.get("measured")
        if isinstance(m, (int, float)) and not isinstance(m, bool):
            out[(t["benchmark"], t["name"])] = float(m)
    return out


def compare(before: Path, after: Path, renamed: dict[str, str] | None = None) -> list[dict[str, Any]]:
    a = json.loads((before / "summary.json").read_text())
    b = json.loads((after / "summary.json").read_text())
    ta, tb = numeric_targets(a), numeric_targets(b)
    ta = {((renamed or {}).get(k[0], k[0]), k[1]): v for k, v in ta.items()}
    rows = []
    for key in ta.keys() & tb.keys():
        rows.append(
            {
                "benchmark": key[0],
                "target": key[1],
                "before": ta[key],
                "after": tb[key],
                "after_over_before": tb[key] / ta[key] if ta[key] else float("nan"),
            }
        )
    return sorted(rows, key=lambda r: (r["benchmark"], r["target"]))


STRESS_KEY = ("group", "case", "formulation", "scheme", "dt")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9 * max(1.0, abs(a))
    return bool(a == b)


def compare_stress(before: Path, after: Path) -> dict[str, Any]:
    """Two stress-suite runs, run by run: the fields that differ (not the wall time) and the totals."""
    runs = [{tuple(r[k] for k in STRESS_KEY): r for r in json.loads(p.read_text())} for p in (before, after)]
    differences = []
    for key in sorted(runs[0].keys() | runs[1].keys(), key=str):
        a, b = runs[0].get(key), runs[1].get(key)
        if a is None or b is None:
            differences.append({"run": list(key), "field": "(missing)"})
            continue
        for f in sorted(a.keys() - {"wall_time"}):
            if not _same(a[f], b.get(f)):
                differences.append({"run": list(key), "field": f, "before": a[f], "after": b.get(f)})
    totals = {
        f: [sum(r[f] for r in side.values() if isinstance(r.get(f), int | float)) for side in runs]
        for f in ("steps", "newton_iterations", "cutbacks")
    }
    return {"runs": [len(side) for side in runs], "differences": differences, "totals_before_after": totals}


def commit_of(results: Path) -> str | None:
    """The commit the benchmarks of ``results/summary.json`` ran on (recorded in each one's JSON)."""
    names = json.loads((results / "summary.json").read_text()).get("benchmarks", {})
    for name in sorted(names):
        f = results / f"{name}.json"
        commit = json.loads(f.read_text()).get("machine_start", {}).get("commit") if f.is_file() else None
        if commit:
            return str(commit)
    return None


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 0.45 * len(rows) + 1.2))
    y = range(len(rows))
    ax.barh(list(y), [r["after_over_before"] for r in rows], color="C0")
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_yticks(list(y), [f"{r['benchmark']}: {r['target'][:55]}" for r in rows], fontsize=7)
    ax.set_xlabel("after / before")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--out", type=Path, default=Path("results") / "benchmark_comparison")
    ap.add_argument("--stress", action="store_true", help="compare two stress_suite.json files")
    ap.add_argument("--renamed", nargs="*", default=[], metavar="OLD=NEW", help="a benchmark's earlier name")
    args = ap.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.stress:
        result = compare_stress(args.before, args.after)
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
        print(f"{result['runs']} runs, {len(result['differences'])} differing fields; {result['totals_before_after']}")
        return
    rows = compare(args.before, args.after, dict(r.split("=", 1) for r in args.renamed))
    doc = {"before_commit": commit_of(args.before), "after_commit": commit_of(args.after), "rows": rows}
    args.out.with_suffix(".json").write_text(json.dumps(doc, indent=1) + "\n")
    plot(rows, args.out.with_suffix(".png"))
    print("| benchmark | target | before | after | after / before |\n|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['benchmark']} | {r['target']} | {r['before']:.3g} | {r['after']:.3g} "
            f"| {r['after_over_before']:.2f} |"
        )


if __name__ == "__main__":
    main()
