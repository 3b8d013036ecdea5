"""Output faults and the run-directory lock: a run whose outputs cannot be written (an unwritable
directory, a full disk) stops with a named OutputFault and keeps every earlier output and its last
checkpoint readable (a restart continues to the uninterrupted result); a second run on a directory
that a live run writes refuses, even with --force; a dead owner's lock is broken."""

from __future__ import annotations

import errno
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest
from runs import read_series, run_raw

import epimech.run.stepping.loop as loop_module
from epimech.run.output import faults as output_faults
from epimech.run.output.checkpoint import CheckpointError
from epimech.run.output.faults import OutputFault
from epimech.run.output.lock import LOCK_FILE, OutputLock, OutputLocked, Owner, process_start
from epimech.run.output.writers import FieldWriter, OutputError, SeriesWriter
from epimech.run.runner import make_run, restart_run
from epimech.scene.schema import load_scene

from mpi4py import MPI

pytestmark = pytest.mark.skipif(int(os.environ.get("PMI_SIZE", "1")) > 1, reason="spawns its own runs")

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}

#: A clamped stretch on a moving 2x2 mesh, 16 steps, checkpoints every 4, fields every 2; exact Newton
#: so that a restart repeats the run to round-off.
CLAMPED = {
    "geometry": {"nx": 2, "ny": 2},
    "boundary": [
        {"name": "left", "type": "velocity", "value": [0.0, 0.0]},
        {"name": "right", "type": "velocity", "value": ["1.0 * x", 0.0]},
    ],
    "time": {"t_end": 0.32, "dt": 0.02, "scheme": "bdf2"},
    "output": {"interval": 2, "checkpoint_interval": 4, "checkpoint_min_seconds": 0},
    "solver": {"reuse_jacobian": False},
}

UNIFORM = {
    "loading": {"type": "stretch", "rate": 1.0, "ratio": 5.0},
    "solver": {"kind": "uniform"},
    "time": {"t_end": 4.0, "dt": 0.002, "scheme": "bdf2"},
    "output": {"checkpoint_interval": 100, "checkpoint_min_seconds": 0},
}


def write_toml(path: Path, raw: dict) -> Path:
    """A scene table (one level of sections, values TOML can take from JSON) as a TOML file."""
    path.write_text(
        "\n".join(f"[{sec}]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in t.items()) for sec, t in raw.items())
    )
    return path


def fail_from(k: int, error: OSError):
    """A replacement for a writer method that raises ``error`` from its k-th call (1-based) on."""
    calls = {"n": 0}

    def install(original):
        def write(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] >= k:
                raise error
            return original(*args, **kwargs)

        return write

    return install


def outputs_readable(out: Path) -> tuple[int, list[float]]:
    """series.h5 rows (every dataset as long as t, all finite), and the fields.xdmf output times
    (every HDF5 dataset the index names exists)."""
    with h5py.File(out / "series.h5", "r") as f:
        rows = f["t"].shape[0]
        assert np.all(np.isfinite(f["c"][...]))
        f.visititems(lambda k, d: None if not isinstance(d, h5py.Dataset) else assert_rows(k, d, rows))
    times: list[float] = []
    if (out / "fields.xdmf").exists():
        root = ET.parse(out / "fields.xdmf").getroot()
        for item in root.iter("DataItem"):
            if item.get("Format") == "HDF":
                file, _, dset = item.text.strip().partition(":")
                with h5py.File(out / file, "r") as f:
                    assert dset in f
        times = [float(g.find("Time").get("Value")) for g in root.find("Domain").findall("Grid[@Name='fields']/Grid")]
    return rows, times


def assert_rows(name: str, d: h5py.Dataset, rows: int) -> None:
    assert d.shape[0] == rows, (name, d.shape, rows)


def assert_same(a: dict, b: dict, atol: float = 1e-12) -> None:
    assert set(a) == set(b) and a["t"].shape == b["t"].shape
    for k in a:
        scale = max(1.0, float(np.nanmax(np.abs(a[k])))) if a[k].dtype.kind == "f" else 1.0
        assert np.allclose(a[k], b[k], rtol=0, atol=atol * scale, equal_nan=True), k


# --- output faults --------------------------------------------------------------------------


class Full:
    """os.statvfs of a disk that is full from the k-th call on (the room check before a fields output)."""

    def __init__(self, k: int) -> None:
        self.k, self.n, self.statvfs = k, 0, os.statvfs

    def __call__(self, path):
        self.n += 1
        st = self.statvfs(path)
        if self.n < self.k:
            return st
        return os.statvfs_result((*st[:4], 10, *st[5:]))  # f_bavail: 10 blocks


@pytest.mark.parametrize(
    "where,k,error,named",
    [
        ("series", 11, OSError(errno.ENOSPC, "No space left on device"), r"series\.h5: \[Errno 28\].*\(free disk"),
        ("fields", 4, PermissionError(errno.EACCES, "Permission denied"), r"fields\.xdmf: \[Errno 13\].*writable"),
        ("room", 4, None, r"fields\.xdmf: \[Errno 28\] No space left on device \(\d+ bytes free, an output needs"),
    ],
)
def test_output_fault_stops_the_run_and_keeps_what_was_written(tmp_path, monkeypatch, where, k, error, named):
    """The k-th write of series.h5 (a full disk: the row of step 10) or of fields.xdmf (a directory
    made read-only, or a disk too full for another output: the output at step 6) fails: the run stops
    after that step with an OutputFault naming the file, the error, the time and the checkpoint at
    step 8 resp. 4; run.json says so, the earlier rows and outputs are readable, the lock is released,
    and a restart (disk freed) from the last checkpoint ends equal to the uninterrupted run."""
    monkeypatch.setattr(loop_module, "SERIES_FLUSH_INTERVAL", 0.0)  # every row is a write
    run_raw(CLAMPED, tmp_path / "ref")
    if where == "room":
        cls, name, original, patched = output_faults.os, "statvfs", os.statvfs, Full(k)
    else:
        cls, name = (SeriesWriter, "_write") if where == "series" else (FieldWriter, "write")
        original = getattr(cls, name)
        patched = fail_from(k, error)(original)
    monkeypatch.setattr(cls, name, patched)
    out = tmp_path / "run"
    step, t_ck, step_ck = (10, 0.16, 8) if where == "series" else (6, 0.08, 4)
    with pytest.raises(OutputFault, match=named) as e:
        run_raw(CLAMPED, out)
    msg = str(e.value)
    assert f"in '{out}' at t = {0.02 * step:.6g} (step {step})" in msg
    assert f"the checkpoint at t = {t_ck:.6g} (step {step_ck}): resume with: epimech run --restart {out}" in msg
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["error"] == msg
    rows, times = outputs_readable(out)
    assert rows == (10 if where == "series" else step + 1)
    assert np.allclose(times, 0.02 * np.arange(0, step + 1 if where == "series" else 6, 2))
    assert not (out / LOCK_FILE).exists()
    monkeypatch.setattr(cls, name, original)  # the disk has space again
    restart_run(out, progress=False)
    assert_same(read_series(tmp_path / "ref"), read_series(out))
    assert outputs_readable(out)[1] == outputs_readable(tmp_path / "ref")[1]


def test_checkpoint_that_cannot_be_written_keeps_the_previous_one(tmp_path, monkeypatch):
    """The second checkpoint's file cannot be created (disk full): CheckpointError, status failed,
    no partial state.h5.tmp, and the first checkpoint (step 4) restarts to the uninterrupted result."""
    run_raw(CLAMPED, tmp_path / "ref")
    original = Path.write_bytes
    calls = {"n": 0}

    def write_bytes(self, data):
        if self.name == "state.h5.tmp":
            calls["n"] += 1
            if calls["n"] == 2:
                original(self, data[: len(data) // 2])  # what a full disk leaves
                raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, data)

    monkeypatch.setattr(Path, "write_bytes", write_bytes)
    out = tmp_path / "run"
    with pytest.raises(CheckpointError, match=r"No space left on device \(the previous checkpoint, if any, is kept\)"):
        run_raw(CLAMPED, out)
    monkeypatch.setattr(Path, "write_bytes", original)
    assert json.loads((out / "run.json").read_text())["status"] == "failed"
    assert not (out / "checkpoint" / "state.h5.tmp").exists()
    restart_run(out, progress=False)
    assert json.loads((out / "run.json").read_text())["restarts"][0]["step"] == 4
    assert_same(read_series(tmp_path / "ref"), read_series(out))


def test_field_writer_that_cannot_be_opened_is_named(tmp_path, monkeypatch):
    """The fields/ directory (or view.py) cannot be made: the run stops before its first step naming
    fields.xdmf, and run.json says failed, not running."""

    def refuse(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(FieldWriter, "__init__", refuse)
    with pytest.raises(OutputFault, match=r"cannot write fields\.xdmf: \[Errno 13\]") as e:
        run_raw(CLAMPED, tmp_path / "run")
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["status"] == "failed" and info["error"] == str(e.value)
    assert not (tmp_path / "run" / LOCK_FILE).exists()


def test_unwritable_directory_at_the_start_is_named(tmp_path, monkeypatch):
    """run.json cannot be written (the directory turned read-only right after it was made): the run
    stops before its first step, naming the file; there is no checkpoint to resume from."""

    def refuse(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(loop_module, "write_json", refuse)
    with pytest.raises(OutputFault, match=r"cannot write run\.json: .*\(step 0\); the run stopped: .*no checkpoint"):
        run_raw(CLAMPED, tmp_path / "run")


#: ``epimech run`` in a child whose files may not grow beyond argv[1] bytes (RLIMIT_FSIZE: writes
#: beyond fail with EFBIG, as CPython ignores SIGXFSZ): a disk that fills, for any user, without a
#: mount. The limit is set once MPI is up (MPICH's UCX start-up maps files larger than the limit).
LIMITED_RUN = """
import resource, sys
from mpi4py import MPI
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
from epimech.cli import main
sys.exit(main(["run", *sys.argv[2:], "--no-progress"]))
"""


def test_file_size_limit_stops_a_run_with_outputs_readable(tmp_path):
    """A real write failure from the kernel: a uniform run (2001 steps, checkpoints every 100, series.h5
    written at each) whose series.h5 may not grow past 300 kB. The run stops with exit status 2 and the
    named error; series.h5 (extended in place when the write failed) still opens with every dataset at
    the checkpoint's rows, and the restart without the limit equals the uninterrupted run (to round-off)."""
    scene = write_toml(tmp_path / "uniform.toml", UNIFORM)
    make_run(load_scene(scene)).run(tmp_path / "ref", progress=False)  # also fills the JIT cache
    out = tmp_path / "run"
    cli = [sys.executable, "-c", LIMITED_RUN, "300000", str(scene), "--out", str(out)]
    r = subprocess.run(cli, env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 2, r.stderr
    assert re.search(r"cannot write series\.h5: \[Errno 27\] File too large \(raise the file size limit", r.stderr)
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and "File too large" in info["error"]
    step_ck = int(re.search(r"the checkpoint at t = [\d.]+ \(step (\d+)\)", info["error"]).group(1))
    assert 100 <= step_ck < 2000
    with h5py.File(out / "series.h5", "r") as f:  # opens; the failed write may have left longer datasets
        assert min(d.shape[0] for d in f.values() if isinstance(d, h5py.Dataset)) >= step_ck + 1
    restart_run(out, progress=False)
    ref, got = read_series(tmp_path / "ref"), read_series(out)
    for k in ref:  # the restart takes the generic loop, the uninterrupted run the lean one: round-off
        np.testing.assert_allclose(got[k], ref[k], rtol=1e-12, atol=1e-14, equal_nan=True, err_msg=k)


# --- the lock --------------------------------------------------------------------------------


def test_live_run_holds_its_directory_even_against_force(tmp_path):
    """A live run (a child process) holds run.lock with its pid and host: a second run on its --out,
    with --force, and a --restart of it refuse, naming the owner; its outputs are untouched; when the
    child exits the lock is gone and --force takes the directory."""
    raw = {
        **UNIFORM,
        "time": {**UNIFORM["time"], "t_end": 1e6},
        "output": {"checkpoint_interval": 50, "checkpoint_min_seconds": 0},
    }
    scene = write_toml(tmp_path / "long.toml", raw)
    out = tmp_path / "live"
    cli = [sys.executable, "-m", "epimech.cli", "run", str(scene), "--out", str(out), "--no-progress"]
    child = subprocess.Popen(cli, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not ((out / "run.log").exists() and "checkpoint at" in (out / "run.log").read_text()):
            assert child.poll() is None and time.monotonic() < deadline, child.stderr.read()
            time.sleep(0.05)
        owner = json.loads((out / LOCK_FILE).read_text())
        assert owner["pid"] == child.pid and owner["host"] == socket.gethostname()
        owner_text = rf"a live run \(pid {child.pid} on {socket.gethostname()}"
        with pytest.raises(OutputLocked, match=owner_text + r".*--force does not stop a live run"):
            make_run(load_scene(scene)).run(out, force=True, progress=False)
        with pytest.raises(OutputLocked, match=owner_text):
            restart_run(out, progress=False)
        assert (out / "checkpoint" / "state.h5").exists() and (out / "run.log").exists()
        assert child.poll() is None  # still running, unharmed
    finally:
        child.send_signal(signal.SIGTERM)  # stops after a checkpoint, releasing the lock
        child.wait(timeout=120)
    assert child.returncode == 143 and not (out / LOCK_FILE).exists()
    make_run(load_scene(raw={**UNIFORM, "time": {"t_end": 0.01, "dt": 0.01}})).run(out, force=True, progress=False)
    assert json.loads((out / "run.json").read_text())["status"] == "completed" and not (out / LOCK_FILE).exists()


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def write_lock(directory: Path, **owner) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "run.json").write_text("{}")
    me = Owner.me()
    data = {"host": me.host, "pid": me.pid, "start": me.start, "command": "epimech run old.toml", "since": "then"}
    path = directory / LOCK_FILE
    path.write_text(json.dumps({**data, **owner}))
    return path


def test_dead_owners_lock_is_broken_with_a_warning(tmp_path, caplog):
    """A lock left by a killed run (its pid is gone, or the pid now names a process that started at
    another time) is broken with a warning: --force then empties and takes the directory."""
    uniform = {**UNIFORM, "time": {"t_end": 0.01, "dt": 0.01}}
    start = process_start(os.getpid())
    cases = {"gone": {"pid": dead_pid()}}
    if start is not None:  # /proc: a reused pid is told from its owner by the start time
        cases["reused"] = {"start": start - 1}
    for name, owner in cases.items():
        lock = write_lock(tmp_path / name, **owner)
        (tmp_path / name / "old.h5").write_text("old output")
        with caplog.at_level(logging.WARNING, logger="epimech"):
            make_run(load_scene(raw=uniform)).run(tmp_path / name, force=True, progress=False)
        assert re.search(rf"breaking the lock '{re.escape(str(lock))}': its owner .* is not running", caplog.text)
        assert not lock.exists() and not (tmp_path / name / "old.h5").exists()
        caplog.clear()


def test_lock_that_cannot_be_checked_is_refused(tmp_path):
    """A lock of another host, or of this process (alive), is refused with the file to delete; a lock
    file without an owner is a run taking it (refused) unless it is old (broken)."""
    other = write_lock(tmp_path / "other", host="elsewhere")
    with pytest.raises(OutputLocked, match=rf"another host .*elsewhere.*delete '{re.escape(str(other))}'"):
        OutputLock(tmp_path / "other", MPI.COMM_WORLD).create(force=True)
    write_lock(tmp_path / "mine")
    with pytest.raises(OutputLocked, match=rf"a live run \(pid {os.getpid()}"):
        OutputLock(tmp_path / "mine", MPI.COMM_WORLD).take()
    with pytest.raises(OutputLocked, match=r"a live run"):  # without --force: say it is live, not just "exists"
        OutputLock(tmp_path / "mine", MPI.COMM_WORLD).create()
    empty = write_lock(tmp_path / "empty")
    empty.write_text("")
    with pytest.raises(OutputLocked, match=r"is being taken by another run"):
        OutputLock(tmp_path / "empty", MPI.COMM_WORLD).take()
    os.utime(empty, (time.time() - 60, time.time() - 60))
    with OutputLock(tmp_path / "empty", MPI.COMM_WORLD).take() as lock:
        assert json.loads(empty.read_text())["pid"] == os.getpid() and lock.path == empty
    assert not empty.exists()
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match=r"does not look like an epimech output directory"):
        OutputLock(tmp_path / "plain", MPI.COMM_WORLD).create(force=True)
    assert (tmp_path / "plain" / "notes.txt").exists() and not (tmp_path / "plain" / LOCK_FILE).exists()
