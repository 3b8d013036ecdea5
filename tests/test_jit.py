"""The JIT cache: a scene built again in the same process compiles nothing new.

The elastic stress is a ``ufl.diff`` with respect to a ``ufl.variable``, whose label counter grows
with every model built in a process; without :mod:`epimech.discretisation.jit` every such model gave its
expressions a new FFCx signature and recompiled them (docs/performance.md, "JIT cache").
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from runs import run_raw, stretch_scene

from epimech.run.uniform.run import UniformRun
from epimech.scene.schema import load_scene

import dolfinx.jit


def cache_files() -> set[Path]:
    return set(Path(dolfinx.jit.get_options()["cache_dir"]).glob("*"))


@pytest.mark.parametrize("kind", ["fem", "uniform"])
def test_same_scene_twice_in_one_process_compiles_nothing(tmp_path, kind):
    raw = stretch_scene(nx=2, dt=0.05, t_end=0.1, energy="euler2")
    raw["output"] = {"interval": 1}  # the field expressions too

    def build(out: Path) -> None:
        if kind == "fem":
            run_raw(raw, out)
        else:
            UniformRun(load_scene(raw=raw)).run(out, progress=False)

    build(tmp_path / "first")  # may compile (cold cache)
    before = cache_files()
    build(tmp_path / "second")
    assert cache_files() - before == set()


UNIFORM_SCENE = """
[loading]
type = "stretch"
rate = 1.0
ratio = 5.0
[solver]
kind = "uniform"
[time]
t_end = 0.1
dt = 0.02
"""


def test_broken_cache_entries_are_compiled_again(tmp_path):
    """A private FFCx cache (XDG_CACHE_HOME) filled by one run, then broken as killed compiles leave it:
    a truncated .so, an empty .so, a compile killed long ago (.c only) and one killed 5 s ago (which
    FFCx waits for, 10 s, then times out on). The next run warns about each, compiles them again and
    gives the same result; every entry is complete afterwards."""
    import json
    import os
    import subprocess
    import sys
    import time

    import h5py
    import numpy as np

    from epimech.discretisation import jit

    env = {**os.environ, "OMP_NUM_THREADS": "1", "XDG_CACHE_HOME": str(tmp_path / "cache")}
    scene = tmp_path / "uniform.toml"
    scene.write_text(UNIFORM_SCENE)

    def run(out: str) -> subprocess.CompletedProcess:
        cli = [sys.executable, "-m", "epimech.cli", "run", str(scene), "--out", str(tmp_path / out), "--no-progress"]
        return subprocess.run(cli, env=env, capture_output=True, text=True, timeout=900)

    r = run("first")
    assert r.returncode == 0, r.stderr
    cache = tmp_path / "cache" / "fenics"
    modules = sorted(f.name.split(".")[0] for f in cache.glob("libffcx_*.c.cached"))
    assert len(modules) >= 4
    so = {m: next(cache.glob(m + ".cpython*.so")) for m in modules}
    data = so[modules[0]].read_bytes()
    so[modules[0]].write_bytes(data[: len(data) // 2])  # a copy or link killed half-way
    so[modules[1]].write_bytes(b"")
    for m, age in ((modules[2], 3600), (modules[3], 5)):  # killed compiles: the lock (.c) is all that is left
        for f in cache.glob(m + ".*"):
            if f.suffix != ".c":
                f.unlink()
        os.utime(cache / (m + ".c"), (time.time() - age, time.time() - age))

    r = run("second")
    assert r.returncode == 0, r.stderr
    for m, why in (
        (modules[0], r"is truncated"),
        (modules[1], r"is empty"),
        (modules[2], r"did not finish \(no change for 3\d\d\d s"),
        (modules[3], r"did not finish \(no change for [1-9]\d s"),  # after FFCx's 10 s wait
    ):
        assert re.search(rf"FFCx cache entry \S*{m} was broken \(its [^)]*{why}", r.stderr), (m, r.stderr)
    assert all((cache / (m + ".c.cached")).exists() for m in modules)
    assert jit.repair_cache(cache) == []
    with h5py.File(tmp_path / "first" / "series.h5") as a, h5py.File(tmp_path / "second" / "series.h5") as b:
        assert np.array_equal(a["M"][...], b["M"][...])
    assert json.loads((tmp_path / "second" / "run.json").read_text())["status"] == "completed"
