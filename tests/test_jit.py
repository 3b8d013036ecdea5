"""The JIT cache: a scene built again in the same process compiles nothing new.

The elastic stress is a ``ufl.diff`` with respect to a ``ufl.variable``, whose label counter grows
with every model built in a process; without :mod:`epimech.discretisation.jit` every such model gave its
expressions a new FFCx signature and recompiled them (docs/performance.md, "JIT cache").
"""

from __future__ import annotations

from pathlib import Path

import pytest
from runs import run_raw, stretch_scene

from epimech.run.homogeneous import HomogeneousRun
from epimech.scene.schema import load_scene

import dolfinx.jit


def cache_files() -> set[Path]:
    return set(Path(dolfinx.jit.get_options()["cache_dir"]).glob("*"))


@pytest.mark.parametrize("kind", ["fem", "homogeneous"])
def test_same_scene_twice_in_one_process_compiles_nothing(tmp_path, kind):
    raw = stretch_scene(nx=2, dt=0.05, t_end=0.1, energy="euler2")
    raw["output"] = {"interval": 1}  # the field expressions too

    def build(out: Path) -> None:
        if kind == "fem":
            run_raw(raw, out)
        else:
            HomogeneousRun(load_scene(raw=raw)).run(out, progress=False)

    build(tmp_path / "first")  # may compile (cold cache)
    before = cache_files()
    build(tmp_path / "second")
    assert cache_files() - before == set()
