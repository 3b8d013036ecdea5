"""solver.reuse_jacobian with MUMPS against the mesh size: Newton iterations, factorisations and time
per step with the factorised Jacobian kept while it contracts (modified Newton) and with a fresh one at
every iteration (exact Newton), and where the kept one starts to pay (``solver.reuse_jacobian = "auto"``).

The stretch-relaxation scene (paper Fig. 3) on nx x nx crossed triangles, ``--steps`` steps of dt = 0.02
during the stretch, 1 rank, MUMPS, the default Newton start. Per mesh the two runs alternate
``--rounds`` times (below 1e4 dofs, where a step takes milliseconds, ``--small-rounds`` times with
``--small-steps`` steps; each run its own process; the order flips every round) so that the load of
other jobs hits both alike; the ratio on / off of the time per step (after the first) is taken within
each pair and its median quoted. Newton iterations and factorisations are exact counts (the same in
every round). Target: no mesh where every pair was faster with the mode that auto
(``jacobian_reuse.choose_reuse``) did not pick.

    python benchmarks/jacobian_reuse.py [--quick] [--nx 8 16 32 64] [--rounds 2] [--steps 20]
        [--small-rounds 4] [--small-steps 80]
    python benchmarks/jacobian_reuse.py --summarise benchmarks/results/jacobian_reuse.json   # no runs
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import common
import numpy as np
import solver_scaling

NAME = "jacobian_reuse"

#: nx of the meshes; dofs ~ 24.3 nx^2 (46 ... 9.9e4; the stress suite runs 1 x 1, 4 x 2 and 4 x 4)
MESHES = (1, 2, 3, 4, 8, 16, 32, 64)
#: meshes below this many dofs (a few ms per step: noisier) get ``--small-rounds`` pairs of
#: ``--small-steps`` steps (80: the whole stretch, t = ln 5 = 1.61, as the 20 steps of the others)
SMALL_DOFS = 1e4
MODES = {"on": "solver.reuse_jacobian=true", "off": "solver.reuse_jacobian=false"}


def worker(nx: int, mode: str, steps: int, out: Path) -> None:
    solver_scaling.worker(nx, "mumps", steps, out, MODES[mode])


def measure(nx: int, mode: str, steps: int, tmp: Path) -> dict:
    """One run in its own process; run.json's numbers."""
    r = common.measure_in_process(__file__, nx, mode, steps, tmp)
    r["mode"] = r.pop("label")
    common.log(
        f"nx {nx:3d} dofs {r['dofs']:6d} reuse {mode:3s}  step {r['time_per_step_after_first']:.4f} s  "
        f"Newton {r['newton_iterations']:4d}  factorisations {r['calls']['setup']:4d}  "
        f"load {r['load_average_before']:.2f}"
    )
    return r


def pairs(nx: int, steps: int, rounds: int, tmp: Path) -> list[dict]:
    """``rounds`` pairs of an on and an off run, the order flipped every round."""
    out = []
    for i in range(rounds):
        order = ("on", "off") if i % 2 == 0 else ("off", "on")
        runs = {mode: measure(nx, mode, steps, tmp) for mode in order}
        ratio = runs["on"]["time_per_step_after_first"] / runs["off"]["time_per_step_after_first"]
        out.append({**runs, "order": list(order), "time_ratio": ratio})
    return out


def summary(nx: int, measured: list[dict]) -> dict:
    """One mesh: exact counts per mode, median times, the median of the pairs' time ratios, and the
    mode that ``solver.reuse_jacobian = "auto"`` picks at this size."""
    from epimech.discretisation.solvers.jacobian_reuse import choose_reuse

    first = measured[0]
    dofs = first["on"]["dofs"]
    row: dict = {"nx": nx, "dofs": dofs, "steps": first["on"]["steps"]}
    for mode in MODES:
        runs = [p[mode] for p in measured]
        row[mode] = {
            "newton_iterations": [r["newton_iterations"] for r in runs],
            "factorisations": [r["calls"]["setup"] for r in runs],
            "time_per_step": float(np.median([r["time_per_step_after_first"] for r in runs])),
            "time_per_step_runs": [r["time_per_step_after_first"] for r in runs],
            "load_average_before": [r["load_average_before"] for r in runs],
        }
    ratios = [p["time_ratio"] for p in measured]
    row["time_ratio_on_off"] = float(np.median(ratios))
    row["time_ratio_pairs"] = ratios
    row["newton_ratio_on_off"] = first["on"]["newton_iterations"] / first["off"]["newton_iterations"]
    row["faster"] = "on" if row["time_ratio_on_off"] < 1 else "off"
    auto = choose_reuse("auto", dofs, "mumps")
    row["auto"] = "on" if auto[0] else "off"
    row["auto_reason"] = auto[1]
    return row


def targets(rows: list[dict], measured: dict[int, list[dict]]) -> list[dict]:
    """Auto's choice against the measurement: the meshes where every pair was faster with the mode auto
    did not pick (required: none; a mesh where the pairs disagree is within the noise either way), and
    for the record the largest median over a mesh's pairs of auto's time per step over the other mode's."""
    against = [r["dofs"] for r in rows if all((p["time_ratio"] < 1) != (r["auto"] == "on") for p in measured[r["nx"]])]
    worst = max(r["time_ratio_on_off"] if r["auto"] == "on" else 1 / r["time_ratio_on_off"] for r in rows)
    return [
        {
            "name": "reuse_jacobian = auto: meshes where every pair was faster the other way",
            "required": "== 0",
            "measured": len(against),
            "meshes": against,
            "met": not against,
            "worst_auto_over_other": worst,
        }
    ]


def crossover(rows: list[dict]) -> dict:
    """The sizes between which reuse starts to pay: the largest mesh where off was faster and the
    smallest above it from which on was faster at every larger mesh."""
    on_from = None
    for r in reversed(rows):
        if r["faster"] != "on":
            break
        on_from = r["dofs"]
    off_below = max((r["dofs"] for r in rows if r["faster"] == "off"), default=None)
    return {"off_faster_up_to_dofs": off_below, "on_faster_from_dofs": on_from}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2, 8, 24, 64 x 64: 8 steps, 1 pair (below 1e4 dofs 20, 2)")
    ap.add_argument("--nx", type=int, nargs="*", default=list(MESHES))
    ap.add_argument("--rounds", type=int, default=2, help="on / off pairs per mesh")
    ap.add_argument("--small-rounds", type=int, default=4, help=f"pairs per mesh below {SMALL_DOFS:g} dofs")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--small-steps", type=int, default=80, help=f"steps per run below {SMALL_DOFS:g} dofs")
    ap.add_argument(
        "--summarise",
        type=Path,
        default=None,
        metavar="JSON",
        help="no runs: recompute the rows, targets and figure of an earlier run's JSON from its pairs",
    )
    ap.add_argument("--worker", nargs=4, metavar=("NX", "MODE", "STEPS", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        nx, mode, steps, out = args.worker
        worker(int(nx), mode, int(steps), Path(out))
        return
    if args.summarise:
        resummarise(args.summarise)
        return
    started = common.machine()
    meshes = [2, 8, 24, 64] if args.quick else args.nx
    large, small = (
        ((8, 1), (20, 2)) if args.quick else ((args.steps, args.rounds), (args.small_steps, args.small_rounds))
    )
    tmp = Path(tempfile.mkdtemp(prefix="epimech-jacobian-reuse-"))
    runs = {nx: pairs(nx, *(small if 24.3 * nx * nx < SMALL_DOFS else large), tmp) for nx in meshes}
    result = analysed(runs)
    common.write_result(NAME, {**result, **vars(args)}, started)
    plot(result["rows"])


def analysed(runs: dict[int, list[dict]]) -> dict:
    """The rows, crossover and targets of the measured pairs (by nx), and the pairs."""
    rows = [summary(nx, measured) for nx, measured in runs.items()]
    return {
        "rows": rows,
        "pairs": {str(nx): p for nx, p in runs.items()},
        "crossover": crossover(rows),
        "targets": targets(rows, runs),
    }


def resummarise(path: Path) -> None:
    """An earlier run's rows, targets and figure recomputed from its pairs (after a change of
    REUSE_MIN_DOFS or of the analysis); the runs and the machine's record stay as measured."""
    doc = json.loads(path.read_text())
    doc.update(analysed({int(nx): p for nx, p in doc["pairs"].items()}))
    doc["summarised"] = {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "command": " ".join(sys.argv)}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    common.log(f"wrote {path}")
    plot(doc["rows"])


def plot(rows: list[dict]) -> None:
    """Time per step of both modes, and the ratios on / off of the time and of the Newton iterations."""
    plt = common.pyplot()
    if plt is None:
        return
    from epimech.discretisation.solvers.jacobian_reuse import REUSE_MIN_DOFS

    dofs = [r["dofs"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for mode in MODES:
        ax[0].loglog(dofs, [r[mode]["time_per_step"] for r in rows], "o-", label=f"reuse {mode}")
    ax[0].set(xlabel="dofs", ylabel="s per step (after the first)", title="stretch scene, MUMPS, 1 rank")
    ax[1].semilogx(dofs, [r["time_ratio_on_off"] for r in rows], "o-", label="time per step, on / off")
    ax[1].semilogx(dofs, [r["newton_ratio_on_off"] for r in rows], "s--", label="Newton iterations, on / off")
    ax[1].axhline(1.0, color="k", lw=0.8)
    ax[1].set(xlabel="dofs", ylabel="ratio", title="reuse on / off (median of alternating pairs)")
    for a in ax:
        a.axvline(REUSE_MIN_DOFS, color="grey", ls=":", lw=1, label="auto: on from here")
        a.legend(fontsize=7)
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
