"""``epimech sweep``: points equal separate runs (on a split communicator), and bad input is refused."""

from __future__ import annotations

import json
import logging
import os
import re
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np
import pytest

from epimech.cli import main
from epimech.run.collective import on_root
from epimech.run.output.lock import LOCK_FILE, OutputLocked, Owner
from epimech.run.runner import run_loaded
from epimech.run.sweep.sweep import read_table, run_sweep
from epimech.scene.schema import load_scene
from epimech.scene.sweep_file import SweepError, load_sweep, parse_sweep

from mpi4py import MPI

SCENE = Path("demos/scenes/contraction_elongation.toml").resolve()
comm = MPI.COMM_WORLD


def shared(tmp_path: Path) -> Path:
    return Path(comm.bcast(str(tmp_path) if comm.rank == 0 else None, root=0))


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    if comm.rank == 0:
        p.write_text(text)
    comm.barrier()
    return p


BASE = f'''[sweep]
scene = "{SCENE}"
set = ["solver.kind=uniform", "time.t_end=3.0"]
'''


def last_row(path: Path) -> dict:
    with h5py.File(path) as f:
        return {k: f[k][-1] for k in ("t", "c", "theta", "M", "grad_v", "sigma")}


def table_row_of_run(out: Path) -> dict[str, float]:
    """What a sweep's table holds of a run in ``out``: its last series row, step and Newton counts."""
    with h5py.File(out / "series.h5") as f:
        row = {"t_final": float(f["t"][-1]), "c": float(f["c"][-1]), "theta": float(f["theta"][-1])}
        row["steps"] = len(f["t"]) - 1
        row["newton_iterations"] = int(np.sum(f["newton_iterations"][:]))
        for k in ("M", "grad_v", "sigma"):
            for a, v in zip(("xx", "xy", "yx", "yy"), np.ravel(f[k][-1]), strict=True):
                row[f"{k}_{a}"] = float(v)
    return row


@pytest.mark.mpi
@pytest.mark.parametrize("scheme", ["midpoint", "bdf2", "backward_euler"])
@pytest.mark.parametrize("uniform_runs", [False, True])
def test_sweep_points_equal_single_runs(tmp_path, uniform_runs, scheme):
    """Batched (default) or one run per point: each table row is the point's own `epimech run`
    (run_loaded into a directory): status, error, t_final, steps, Newton iterations, c, theta, M, grad_v,
    sigma, to 1e-10 of each value's scale (at least 1) batched and exactly with uniform_runs, whose
    point directories hold the single run's whole series. Points of one batch have different numbers
    of breakpoints (none, one, two): a BDF2 point must keep its history between its own breakpoints."""
    d = shared(tmp_path)
    opt = "uniform_runs = true\n" if uniform_runs else ""
    base = BASE.replace('"time.t_end=3.0"]', f'"time.t_end=3.0", "time.scheme={scheme}"]')
    grid = '[grid]\n"model.zetaQ" = [-0.5, 0.3]\n"time.breakpoints" = [[], [1.0], [0.7, 2.2]]\n'
    path = write(d, base + opt + grid)
    sweep = load_sweep(path)
    rows = run_sweep(sweep, d / "out", comm, progress=False)
    assert [r["status"] for r in rows] == ["completed"] * 6
    table = read_table(d / "out" / "sweep.h5")
    assert list(table["point"]) == list(range(6))
    assert (d / "out" / "sweep.png").exists() and (d / "out" / "sweep.csv").exists()
    assert (d / "out" / "points").exists() == uniform_runs
    # compared on rank 0, asserted on every rank: a failure on rank 0 alone would leave the others
    # in the next test's collectives
    problems = on_root(comm, lambda: sweep_row_differences(d, table, scheme, uniform_runs))
    assert not problems, "\n".join(problems)


def sweep_row_differences(d: Path, table: dict, scheme: str, uniform_runs: bool) -> list[str]:
    """Where the table rows of test_sweep_points_equal_single_runs leave their points' single runs."""
    problems = []
    for i, (zq, bps) in enumerate((zq, b) for zq in (-0.5, 0.3) for b in ([], [1.0], [0.7, 2.2])):
        assert table["model.zetaQ"][i] == zq and json.loads(table["time.breakpoints"][i]) == bps
        overrides = ["solver.kind=uniform", "time.t_end=3.0", f"time.scheme={scheme}"]
        scene = load_scene(SCENE, [*overrides, f"model.zetaQ={zq}", f"time.breakpoints={bps}"])
        run_loaded(scene, d / f"single{i}", progress=False, comm=MPI.COMM_SELF)
        assert table["status"][i] == "completed" and table["error"][i] == ""
        for k, want in table_row_of_run(d / f"single{i}").items():
            tol = 0.0 if uniform_runs else 1e-10 * max(1.0, abs(want))
            if not abs(table[k][i] - want) <= tol:
                problems.append(f"point {i} (zetaQ {zq}, breakpoints {bps}): {k} {table[k][i]!r} against {want!r}")
        if uniform_runs:
            with (
                h5py.File(d / f"single{i}" / "series.h5") as a,
                h5py.File(d / "out" / "points" / f"{i:04d}" / "series.h5") as b,
            ):
                assert sorted(a) == sorted(b)
                same = {k: np.array_equal(a[k][:], b[k][:], equal_nan=True) for k in a}
                problems += [f"point {i}: series column {k} differs" for k, ok in same.items() if not ok]
    return problems


SAMPLE = '[sweep]\nscene = "SCENE"\n[sample]\nmethod = "latin_hypercube"\n'
RANGE = 'points = 4\n[sample.ranges]\n"model.eta" = {min = 1, max = 2}\n'


@pytest.mark.parametrize(
    "text, message",
    [
        ('[grid]\n"model.zetaQ" = [1.0]\n[extra]\n', "unknown section '[extra]'"),
        ('[sweep]\nscene = "SCENE"\nbogus = 1\n[grid]\n"model.zetaQ" = [1.0]\n', "unknown key 'sweep.bogus'"),
        ('[sweep]\nscene = "SCENE"\n', "empty grid"),
        ('[sweep]\nscene = "SCENE"\n[grid]\n"model.zetaQ" = []\n', "grid 'model.zetaQ' is an empty list"),
        (
            '[sweep]\nscene = "SCENE"\n[grid]\n"model.nonsense" = [1.0]\n',
            "grid key 'model.nonsense' is not a scene key",
        ),
        ('[sweep]\nscene = "SCENE"\n[grid]\nzetaQ = [1.0]\n', "grid key 'zetaQ' is not a scene key"),
        ('[sweep]\nscene = "SCENE"\n[grid]\n"boundary.name" = ["top"]\n', "not a scene key"),
        ('[sweep]\nscene = "SCENE"\n[grid]\n"model.eta" = [1.0, -2.0]\n', "sweep point 1 (model.eta = -2.0)"),
        ('[sweep]\nscene = "SCENE"\n[grid]\n"model.eta" = "abc"\n', "must be a list of values or a range"),
        ('[sweep]\nscene = "SCENE"\n[grid]\n"model.eta" = {start = 1, num = 3}\n', "needs start, stop and num"),
        ('[sweep]\nscene = "SCENE"\nranks_per_point = 0\n[grid]\n"model.eta" = [1.0]\n', "ranks_per_point"),
        ('[sweep]\nscene = "missing.toml"\n[grid]\n"model.eta" = [1.0]\n', "does not exist"),
        (
            '[sweep]\nscene = "SCENE"\nset = ["model.eta=2.0"]\n[grid]\n"model.eta" = [1.0]\n',
            "both in sweep.set and in the grid",
        ),
        (
            SAMPLE.replace("latin_hypercube", "sobol") + RANGE,
            "sample.method = 'sobol' is not a known sampling (known: latin_hypercube)",
        ),
        (
            SAMPLE + 'points = 4\n[sample.ranges]\n"model.eta" = {min = 1}\n',
            "sample range 'model.eta' has no bound max",
        ),
        (
            SAMPLE + 'points = 4\n[sample.ranges]\n"model.eta" = {}\n',
            "sample range 'model.eta' has no bound min and max",
        ),
        (
            SAMPLE + 'points = 0\n[sample.ranges]\n"model.eta" = {min = 1, max = 2}\n',
            "sample.points = 0",
        ),
        ('[sweep]\nscene = "SCENE"\n[points]\ncsv = "nowhere.csv"\n', "does not exist"),
        (
            '[sweep]\nscene = "SCENE"\n[points]\ncsv = "p.csv"\n[grid]\n"model.eta" = [1.0]\n',
            "gives its points twice",
        ),
        (
            '[sweep]\nscene = "SCENE"\ncontinuation = "model.eta"\n[grid]\n"model.zetaQ" = [1.0]\n',
            "sweep.continuation = 'model.eta' must be one of the [grid] keys",
        ),
    ],
)
def test_bad_sweep_input(tmp_path, text, message):
    raw_text = text.replace("SCENE", str(SCENE))
    import tomllib

    with pytest.raises(SweepError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        parse_sweep(tomllib.loads(raw_text), tmp_path / "s.toml")


def test_csv_with_unknown_keys_is_named(tmp_path):
    (tmp_path / "p.csv").write_text("model.zetaQ,model.bogus\n0.1,2\n")
    raw = {"sweep": {"scene": str(SCENE)}, "points": {"csv": "p.csv"}}
    with pytest.raises(SweepError, match=r"points.csv 'p.csv' key 'model.bogus' is not a scene key"):
        parse_sweep(raw, tmp_path / "s.toml")
    (tmp_path / "p.csv").write_text("model.zetaQ,model.betaQ\n0.1\n")
    with pytest.raises(SweepError, match="line 2: 1 values for 2 keys"):
        parse_sweep(raw, tmp_path / "s.toml")


def test_latin_hypercube_uses_every_stratum_once(tmp_path):
    ranges = {"model.zetaQ": {"min": -1.0, "max": 1.0}, "model.eta": {"min": 0.1, "max": 10.0, "spacing": "log"}}
    raw = {
        "sweep": {"scene": str(SCENE)},
        "sample": {"method": "latin_hypercube", "points": 17, "seed": 3, "ranges": ranges},
    }
    sweep = parse_sweep(raw, tmp_path / "s.toml")
    z = np.array([p["model.zetaQ"] for p in sweep.points])
    e = np.array([p["model.eta"] for p in sweep.points])
    assert sorted(np.floor((z + 1.0) / 2.0 * 17).astype(int)) == list(range(17))
    assert sorted(np.floor(np.log(e / 0.1) / np.log(100.0) * 17).astype(int)) == list(range(17))
    again = parse_sweep(raw, tmp_path / "s.toml")
    assert again.points == sweep.points  # seeded
    assert [s.model.zetaQ for s in sweep.scenes] == list(z)


def table_without_wall_time(path: Path) -> dict:
    return {k: v for k, v in read_table(path).items() if k != "wall_time"}


def assert_tables_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if a[k].dtype.kind == "f":
            assert np.array_equal(a[k], b[k], equal_nan=True), k
        else:
            assert list(a[k]) == list(b[k]), k


def test_csv_point_list_equals_the_grid(tmp_path):
    grid = write(tmp_path, BASE + '[grid]\n"model.zetaQ" = [-0.5, 0.3]\n"model.betaQ" = [0.1, 0.2]\n')
    run_sweep(load_sweep(grid), tmp_path / "grid", MPI.COMM_SELF, progress=False)
    (tmp_path / "p.csv").write_text("model.zetaQ,model.betaQ\n-0.5,0.1\n-0.5,0.2\n0.3,0.1\n0.3,0.2\n")
    (tmp_path / "l.toml").write_text(BASE + '[points]\ncsv = "p.csv"\n')
    run_sweep(load_sweep(tmp_path / "l.toml"), tmp_path / "list", MPI.COMM_SELF, progress=False)
    assert_tables_equal(
        table_without_wall_time(tmp_path / "grid" / "sweep.h5"), table_without_wall_time(tmp_path / "list" / "sweep.h5")
    )


def test_continuation_starts_each_point_from_its_neighbours_final_state(tmp_path):
    """Along the continuation axis a point starts from the final M of the one before: a repeated
    value is steady at once; the steady states are those of fresh starts."""
    steady = f'''[sweep]
scene = "{SCENE}"
set = ["solver.kind=uniform", "time.t_end=200.0", "time.steady_tol=1e-11"]
CONT
[grid]
"model.zetaQ" = [-0.6, -0.3]
"model.betaQ" = [0.05, 0.15, 0.15, 0.2]
'''
    (tmp_path / "a.toml").write_text(steady.replace("CONT", ""))
    (tmp_path / "b.toml").write_text(steady.replace("CONT", 'continuation = "model.betaQ"'))
    fresh = run_sweep(load_sweep(tmp_path / "a.toml"), tmp_path / "a", MPI.COMM_SELF, progress=False)
    cont = run_sweep(load_sweep(tmp_path / "b.toml"), tmp_path / "b", MPI.COMM_SELF, progress=False)
    for f, c in zip(fresh, cont, strict=True):
        assert c["status"] == "completed"
        assert abs(c["c"] - f["c"]) < 1e-8 and abs(c["grad_v_xx"] - f["grad_v_xx"]) < 1e-8
    for line in (0, 4):  # zetaQ = -0.6: points 0-3, -0.3: 4-7
        assert cont[line]["steps"] == fresh[line]["steps"]  # a line's first point starts afresh
        assert fresh[line + 2]["steps"] > 50 and cont[line + 2]["steps"] <= 3  # the repeat is steady at once
    assert sum(r["steps"] for r in cont) < sum(r["steps"] for r in fresh)


def test_killed_sweep_resumes_to_the_table_of_an_uninterrupted_one(tmp_path):
    """SIGKILL while the table grows, then --resume: the completed rows stay as they were (their
    wall times too), the others are run, and the table equals that of a sweep never stopped."""
    import os
    import signal
    import subprocess
    import sys
    import time

    text = f'''[sweep]
scene = "{SCENE}"
set = ["solver.kind=uniform", "time.t_end=100.0", "time.steady_tol=0.0", "time.dt=0.1"]
batch_size = 1
[grid]
"model.zetaQ" = [-0.5, -0.4, -0.3, -0.2, -0.1, 0.1, 0.2, 0.3]
'''
    (tmp_path / "s.toml").write_text(text)
    run_sweep(load_sweep(tmp_path / "s.toml"), tmp_path / "whole", MPI.COMM_SELF, progress=False)
    env = {**os.environ, "PYTHONPATH": str(Path.cwd()), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "epimech.cli", "sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "k")]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    csv_path = tmp_path / "k" / "sweep.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if csv_path.exists() and csv_path.read_text().count("\n") >= 3:  # header + 2 points
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = csv_path.read_text().splitlines()
    assert 3 <= len(before) <= 8  # killed part-way
    assert main(["sweep", str(tmp_path / "s.toml"), "--resume", str(tmp_path / "k"), "--no-progress"]) == 0
    assert_tables_equal(
        table_without_wall_time(tmp_path / "whole" / "sweep.h5"), table_without_wall_time(tmp_path / "k" / "sweep.h5")
    )
    kept = {line.split(",")[0]: line for line in before[1:]}
    after = {line.split(",")[0]: line for line in (tmp_path / "k" / "sweep.csv").read_text().splitlines()[1:]}
    for point, line in kept.items():
        assert after[point] == line  # left untouched, wall time included
    with pytest.raises(SweepError, match="holds a sweep of another scene or other overrides"):
        other = load_sweep(write(tmp_path, BASE + '[grid]\n"model.zetaQ" = [1.0]\n'))
        run_sweep(other, tmp_path / "k", MPI.COMM_SELF, progress=False, resume=True)
    with pytest.raises(SweepError, match="holds a different sweep"):
        fewer = load_sweep(write(tmp_path, text.replace("-0.5, -0.4, ", "")))
        run_sweep(fewer, tmp_path / "k", MPI.COMM_SELF, progress=False, resume=True)
    assert_tables_equal(
        table_without_wall_time(tmp_path / "whole" / "sweep.h5"), table_without_wall_time(tmp_path / "k" / "sweep.h5")
    )


def test_a_live_sweep_holds_its_directory(tmp_path):
    """A sweep holds run.lock in its directory while it runs (gone when it ends): another sweep on it,
    with --force or --resume, refuses while the owner lives, naming it, and leaves its table alone."""
    sweep = load_sweep(write(tmp_path, BASE + '[grid]\n"model.zetaQ" = [0.5, 1.0]\n'))
    out = tmp_path / "held"
    run_sweep(sweep, out, MPI.COMM_SELF, progress=False)
    assert not (out / LOCK_FILE).exists()
    table = (out / "sweep.csv").read_text()
    (out / LOCK_FILE).write_text(json.dumps(asdict(Owner.me())))  # a live owner: this process
    for how in ({"force": True}, {"resume": True}):
        with pytest.raises(OutputLocked, match=re.escape(f"'{out}' is being written by a live run (pid {os.getpid()}")):
            run_sweep(sweep, out, MPI.COMM_SELF, progress=False, **how)
    assert (out / "sweep.csv").read_text() == table


def test_a_sweeps_progress_is_logged_not_printed(tmp_path, caplog, capsys):
    """With progress on, the points to run, each task and the end go through the ``epimech`` loggers
    (the CLI shows them on rank 0's stderr); nothing is written to stdout."""
    sweep = load_sweep(write(tmp_path, BASE + '[grid]\n"model.zetaQ" = [0.5, 1.0]\n'))
    with caplog.at_level(logging.INFO, logger="epimech"):
        run_sweep(sweep, tmp_path / "out", MPI.COMM_SELF, progress=True)
    messages = [r.getMessage() for r in caplog.records if r.name.startswith("epimech.run.sweep")]
    assert "2 of 2 point(s) to run on 1 group(s) of 1 rank(s)" in messages[0], messages
    assert any(re.fullmatch(r"task 1 of \d+ \(.*\) done in .* s", m) for m in messages), messages
    assert messages[-1].startswith("sweep done in") and messages[-1].endswith(str(tmp_path / "out" / "sweep.csv"))
    assert capsys.readouterr().out == ""


def test_bad_sweep_from_the_command_line(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(f'[sweep]\nscene = "{SCENE}"\n[grid]\n"model.nonsense" = [1.0]\n')
    assert main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "grid key 'model.nonsense' is not a scene key" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_failed_point_of_a_batch_is_recorded_and_the_others_go_on(tmp_path):
    shear = Path("demos/scenes/shear_flow.toml").resolve()
    text = f"""[sweep]
scene = "{shear}"
set = ["solver.kind=uniform", "time.dt=5.0", "time.max_cutbacks=0", "time.t_end=20.0"]
[grid]
"loading.sigma_b" = [0.5, 50.0, 1.0]
"""
    rows = run_sweep(load_sweep(write(tmp_path, text)), tmp_path / "out", MPI.COMM_SELF, progress=False)
    assert [r["status"] for r in rows] == ["completed", "failed", "completed"]
    assert "did not converge (DIVERGED_FUNCTION_NANORINF" in rows[1]["error"] and not rows[0]["error"]
    single = load_scene(shear, ["solver.kind=uniform", "time.dt=5.0", "time.max_cutbacks=0", "time.t_end=20.0"])
    run_loaded(single, tmp_path / "alone", progress=False, comm=MPI.COMM_SELF)
    assert abs(rows[0]["c"] - last_row(tmp_path / "alone" / "series.h5")["c"]) < 1e-10
    assert read_table(tmp_path / "out" / "sweep.h5")["status"][1] == "failed"
