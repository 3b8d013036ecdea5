"""Input read by rank 0 for every rank (:func:`epimech.run.collective.on_root`).

Every rank reading a file itself can read different bytes (a file rewritten while the ranks read
it): the ranks then build different runs and hang in mismatched collectives, or one refuses the
file while the others wait for it. The 2-rank pass (``make test-mpi``) runs these on both ranks.
"""

from __future__ import annotations

import json
import pickle
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest
from runs import run_raw, stretch_scene

from epimech.errors import EpimechError
from epimech.run.collective import _portable, on_root
from epimech.scene.schema import SceneError, load_scene
from epimech.scene.sweep_file import load_sweep

from mpi4py import MPI


@pytest.mark.mpi
def test_every_rank_gets_rank_zeros_result(comm):
    assert on_root(comm, lambda: comm.rank) == 0
    assert on_root(comm, lambda: 1 // comm.rank if comm.rank else "read") == "read"  # only rank 0 reads


@pytest.mark.mpi
def test_an_error_on_rank_zero_is_raised_on_every_rank(comm, shared_tmp):
    """A bad scene file is refused with the same message on every rank (none goes on alone)."""
    if comm.rank == 0:
        (shared_tmp / "scene.toml").write_text("[model]\neta7 = 1.0\n")
    comm.barrier()
    with pytest.raises(SceneError, match="eta7"):
        on_root(comm, lambda: load_scene(shared_tmp / "scene.toml"))
    messages = comm.allgather(_message(lambda: on_root(comm, lambda: load_scene(shared_tmp / "scene.toml"))))
    assert len(set(messages)) == 1


@pytest.mark.mpi
def test_a_scene_is_handed_to_every_rank_whole(comm, shared_tmp):
    """The scene every rank gets is rank 0's, field by field (it crosses MPI as a whole object)."""
    if comm.rank == 0:
        (shared_tmp / "scene.toml").write_text("[model]\neta1 = 2.5\n[time]\nt_end = 1.2\ndt = 0.1\n")
    comm.barrier()
    scene = on_root(comm, lambda: load_scene(shared_tmp / "scene.toml", ["model.nu1=0.3"]))
    assert scene == load_scene(shared_tmp / "scene.toml", ["model.nu1=0.3"])
    assert len(set(comm.allgather(repr(scene)))) == 1


@pytest.mark.mpi
def test_a_result_that_cannot_cross_mpi_is_an_error_on_every_rank(comm):
    """A result that does not pickle stops every rank with the pickling error (none waits for it)."""
    if comm.size == 1:
        pytest.skip("one rank: the result does not cross MPI")
    with pytest.raises(TypeError, match="pickle"):
        on_root(comm, threading.Lock)


DEMOS = Path(__file__).resolve().parents[1] / "demos"


@pytest.mark.parametrize("path", sorted(DEMOS.glob("scenes/*.toml")) + sorted(DEMOS.glob("sweeps/*.toml")))
def test_scenes_and_sweeps_cross_mpi_unchanged(path):
    """What `epimech run` and `epimech sweep` read on rank 0 reaches the others equal (it pickles)."""
    loaded = load_sweep(path) if path.parent.name == "sweeps" else load_scene(path)
    assert pickle.loads(pickle.dumps(loaded)) == loaded


def test_an_error_that_cannot_cross_mpi_keeps_its_message():
    """An exception that does not pickle (it holds a lock) is raised as an EpimechError with its text."""

    class Unpicklable(EpimechError):
        def __init__(self, message: str) -> None:
            super().__init__(message)
            self.lock = threading.Lock()

    out = _portable(Unpicklable("the mesh tag 'wall' is missing"))
    assert type(out) is EpimechError and str(out) == "the mesh tag 'wall' is missing"
    assert type(_portable(ValueError("x"))) is ValueError
    with pytest.raises(SceneError, match="serial"):
        on_root(MPI.COMM_SELF, lambda: (_ for _ in ()).throw(SceneError("serial")))


@pytest.mark.mpi
def test_whether_a_checkpoint_is_old_enough_is_rank_zeros_call(comm, shared_tmp, monkeypatch):
    """output.checkpoint_min_seconds is judged by rank 0's clock for every rank: with rank 1's clock
    racing ahead (it would find every due checkpoint old enough, rank 0 none), no rank starts the
    collective write alone (which hangs the run) and only the final checkpoint is written."""
    if comm.rank == 1:
        ticks = iter(range(1, 10**9))
        monkeypatch.setattr("epimech.run.stepping.loop.time", SimpleNamespace(perf_counter=lambda: 1e7 * next(ticks)))
    raw = stretch_scene(nx=2, dt=0.05, t_end=0.3)
    raw["output"].update(checkpoint_interval=2, checkpoint_min_seconds=1e6)
    run_raw(raw, shared_tmp / "run")
    if comm.rank == 0:
        assert (shared_tmp / "run" / "run.log").read_text().count("checkpoint at") == 1
        assert json.loads((shared_tmp / "run" / "run.json").read_text())["status"] == "completed"


@pytest.mark.mpi
def test_a_broken_run_record_stops_a_restart_on_every_rank(comm, shared_tmp):
    """A run.json that rank 0 cannot parse is a CheckpointError naming it on every rank (the other
    ranks used to wait for rank 0's broadcast forever)."""
    from epimech.run.runner import make_run

    raw = stretch_scene(nx=2, dt=0.05, t_end=0.1)
    run_raw(raw, shared_tmp / "run")
    if comm.rank == 0:
        (shared_tmp / "run" / "run.json").write_text('{"status": "compl')
    comm.barrier()
    message = _message(lambda: make_run(load_scene(raw=raw)).run(shared_tmp / "run", progress=False, restart=True))
    assert "run.json' cannot be read" in message and message.startswith("CheckpointError")
    assert len(set(comm.allgather(message))) == 1


@pytest.mark.mpi
def test_a_broken_sweep_record_stops_a_resume_on_every_rank(comm, shared_tmp):
    """--resume of a directory whose sweep.json does not parse: a SweepError on every rank."""
    from epimech.run.sweep.sweep import run_sweep
    from epimech.scene.sweep_file import SweepError, parse_sweep

    scene = Path("demos/scenes/contraction_elongation.toml").resolve()
    sweep = parse_sweep({"sweep": {"name": "broken", "scene": str(scene)}, "grid": {"model.zetaQ": [0.5, 1.0]}})
    if comm.rank == 0:
        (shared_tmp / "k").mkdir()
        (shared_tmp / "k" / "sweep.json").write_text("{")
    comm.barrier()
    with pytest.raises(SweepError, match="sweep.json' cannot be read"):
        run_sweep(sweep, shared_tmp / "k", comm, progress=False, resume=True)


def _message(action) -> str:
    try:
        action()
    except EpimechError as e:
        return f"{type(e).__name__}: {e}"
    return "no error"
