"""``epimech sweep``: points equal separate runs (on a split communicator), and bad input is refused."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from epimech.cli import main
from epimech.run.runner import run_loaded
from epimech.run.sweep import SweepError, load_sweep, parse_sweep, read_table, run_sweep
from epimech.scene.schema import load_scene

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
set = ["solver.kind=homogeneous", "time.t_end=3.0"]
'''


def last_row(path: Path) -> dict:
    with h5py.File(path) as f:
        return {k: f[k][-1] for k in ("t", "c", "theta", "M", "grad_v", "sigma")}


@pytest.mark.mpi
@pytest.mark.parametrize("uniform_runs", [False, True])
def test_sweep_points_equal_single_runs(tmp_path, uniform_runs):
    """Batched (default) or one run per point: each row is the single run's last series row (to
    1e-10 batched, exactly with uniform_runs, whose point directories hold the same series)."""
    d = shared(tmp_path)
    opt = "uniform_runs = true\n" if uniform_runs else ""
    path = write(d, BASE + opt + '[grid]\n"model.zetaQ" = [-0.5, 0.3]\n"model.betaQ" = [0.1, 0.2]\n')
    sweep = load_sweep(path)
    rows = run_sweep(sweep, d / "out", comm, progress=False)
    assert [r["status"] for r in rows] == ["completed"] * 4
    table = read_table(d / "out" / "sweep.h5")
    assert list(table["point"]) == [0, 1, 2, 3]
    assert (d / "out" / "sweep.png").exists() and (d / "out" / "sweep.csv").exists()
    assert (d / "out" / "points").exists() == uniform_runs
    if comm.rank == 0:
        for i, (zq, bq) in enumerate([(-0.5, 0.1), (-0.5, 0.2), (0.3, 0.1), (0.3, 0.2)]):
            assert table["model.zetaQ"][i] == zq and table["model.betaQ"][i] == bq
            scene = load_scene(
                SCENE, ["solver.kind=homogeneous", "time.t_end=3.0", f"model.zetaQ={zq}", f"model.betaQ={bq}"]
            )
            run_loaded(scene, d / f"single{i}", progress=False, comm=MPI.COMM_SELF)
            ref = last_row(d / f"single{i}" / "series.h5")
            tol = 0.0 if uniform_runs else 1e-10
            assert table["t_final"][i] == ref["t"]
            assert abs(table["c"][i] - ref["c"]) <= tol
            for k in ("M", "grad_v", "sigma"):
                got = [table[f"{k}_{a}"][i] for a in ("xx", "xy", "yx", "yy")]
                assert np.max(np.abs(np.array(got) - np.ravel(ref[k]))) <= tol
            if uniform_runs:
                with (
                    h5py.File(d / f"single{i}" / "series.h5") as a,
                    h5py.File(d / "out" / "points" / f"{i:04d}" / "series.h5") as b,
                ):
                    for k in ("c", "M", "grad_v", "sigma"):
                        assert np.array_equal(a[k][:], b[k][:], equal_nan=True)
    comm.barrier()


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
    ],
)
def test_bad_sweep_input(tmp_path, text, message):
    raw_text = text.replace("SCENE", str(SCENE))
    import tomllib

    with pytest.raises(SweepError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        parse_sweep(tomllib.loads(raw_text), tmp_path / "s.toml")


def test_bad_sweep_from_the_command_line(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(f'[sweep]\nscene = "{SCENE}"\n[grid]\n"model.nonsense" = [1.0]\n')
    assert main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "grid key 'model.nonsense' is not a scene key" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
