"""run.json is one typed record: the same contract for every solver, read back without loss."""

from __future__ import annotations

import json

from runs import stretch_scene

from epimech.run.output.record import RunRecord, read_run_json
from epimech.run.runner import make_run, restart_run
from epimech.scene.schema import load_scene

#: Keys every run.json has (the output contract of the README), whatever the solver.
CONTRACT = {
    "epimech_version",
    "dolfinx_version",
    "python",
    "ranks",
    "solver",
    "scene_file",
    "overrides",
    "scene",
    "loading",
    "compile_time",
    "command",
    "dofs",
    "cells",
    "frame",
    "active_coefficients",
    "pressure_pinned",
    "constraints",
    "petsc_options",
    "status",
    "error",
    "steps",
    "t_final",
    "wall_time",
    "time_per_step",
    "time_first_step",
    "time_per_step_after_first",
    "newton_iterations",
    "cutbacks",
    "rejections",
    "steady",
}


def test_every_solver_writes_the_same_record_and_it_reads_back_unchanged(tmp_path):
    infos = {}
    for kind in ("fem", "uniform"):
        raw = stretch_scene(nx=1, dt=0.05, t_end=0.2)
        raw["solver"] = {"kind": kind}
        with make_run(load_scene(raw=raw)) as run:
            summary = run.run(tmp_path / kind, progress=False)
        info = json.loads((tmp_path / kind / "run.json").read_text())
        assert set(info) >= CONTRACT, (kind, CONTRACT - set(info))
        assert info["status"] == "completed" and info["steps"] == summary.steps == 4 and info["solver"] == kind
        assert info["newton_iterations"] == summary.newton_iterations > 0
        assert RunRecord.from_json(info).to_json() == info  # nothing lost or added by reading it
        infos[kind] = info
    extra = set(infos["fem"]) - set(infos["uniform"])
    assert extra <= {"solver_metrics"}, extra  # the 2D run adds its solver's metrics, nothing else


def test_a_restart_continues_the_record_and_keeps_keys_it_does_not_know(tmp_path):
    raw = stretch_scene(nx=1, dt=0.05, t_end=0.2)
    raw["solver"] = {"kind": "uniform"}
    out = tmp_path / "r"
    with make_run(load_scene(raw=raw)) as run:
        run.run(out, progress=False)
    info = json.loads((out / "run.json").read_text())
    info["written_by_a_later_version"] = {"x": 1}
    (out / "run.json").write_text(json.dumps(info))
    restart_run(out, ["time.t_end=0.3"], progress=False)
    after = read_run_json(out).to_json()
    with make_run(load_scene(raw={**raw, "time": {**raw["time"], "t_end": 0.3}})) as run:
        whole = run.run(tmp_path / "whole", progress=False).info  # the same run, not interrupted
    assert after["newton_iterations"] == whole["newton_iterations"] and after["cutbacks"] == whole["cutbacks"]
    assert after["written_by_a_later_version"] == {"x": 1}
    assert after["steps"] == 6 and after["t_final"] == 0.3 and after["status"] == "completed"
    (entry,) = after["restarts"]
    assert entry["t"] == 0.2 and entry["step"] == 4 and entry["previous_status"] == "completed"
    assert entry["previous_t_final"] == 0.2 and entry["overrides"] == ["time.t_end=0.3"]
    assert after["wall_time_before_restart"] == info["wall_time"] <= after["wall_time"]
