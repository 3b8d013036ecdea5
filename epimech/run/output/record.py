"""run.json: the record of a run, one typed object built here.

A run writes its record when it starts (``status = "running"``) and when it ends (completed,
failed or interrupted, with its counts and timings); a restart continues the record of the run it
resumes, adding an entry to ``restarts``. What a solver says of itself (dofs, frame, constraints, ...)
is its :class:`SolverRecord`. Keys of a record that this version does not know (written by another
version) are kept as they are.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from epimech import __version__
from epimech.run.output.checkpoint import CheckpointError
from epimech.scene.schema import Scene

import dolfinx


@dataclass
class SolverRecord:
    """What a solver writes of itself into run.json."""

    dofs: int
    cells: int
    frame: str
    active_coefficients: list[str]
    pressure_pinned: bool
    constraints: dict[str, Any]
    petsc_options: dict[str, Any]


@dataclass
class RunRecord:
    """The contents of run.json (the output contract in the README lists every key)."""

    solver: str
    scene_file: str | None
    overrides: list[str]
    scene: dict[str, Any]
    loading: dict[str, Any]
    compile_time: float
    ranks: int
    command: str = field(default_factory=lambda: " ".join(sys.argv))
    epimech_version: str = __version__
    dolfinx_version: str = dolfinx.__version__
    python: str = field(default_factory=platform.python_version)
    solver_record: SolverRecord | None = None
    status: str = "running"
    error: str | None = None
    steps: int | None = None
    t_final: float | None = None
    wall_time: float | None = None
    time_per_step: float | None = None
    time_first_step: float | None = None  # + the symbolic factorisation
    time_per_step_after_first: float | None = None
    newton_iterations: int | None = None
    cutbacks: int | None = None
    rejections: int | None = None
    steady: bool | None = None
    solver_metrics: dict[str, Any] | None = None
    restarts: list[dict[str, Any]] = field(default_factory=list)
    wall_time_before_restart: float | None = None
    other: dict[str, Any] = field(default_factory=dict)  # keys of another version's record

    @classmethod
    def of_run(
        cls, scene: Scene, *, loading: dict[str, Any], compile_time: float, ranks: int, solver: SolverRecord
    ) -> RunRecord:
        """The record of a fresh run of ``scene``."""
        return cls(
            solver=scene.solver.kind,
            scene_file=str(scene.path) if scene.path else None,
            overrides=list(scene.overrides),
            scene=scene.to_dict(),
            loading=dict(loading),
            compile_time=compile_time,
            ranks=ranks,
            solver_record=solver,
        )

    def to_json(self) -> dict[str, Any]:
        """run.json's object: the solver's entries beside the run's, the unknown keys kept."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in _NESTED}
        if self.solver_record is not None:
            out.update(dataclasses.asdict(self.solver_record))
        if self.solver_metrics is None:
            del out["solver_metrics"]
        if not self.restarts:
            del out["restarts"]
        if self.wall_time_before_restart is None:
            del out["wall_time_before_restart"]
        return {**self.other, **out}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunRecord:
        """A record read back (a restart continues it)."""
        names = {f.name for f in dataclasses.fields(cls)} - _NESTED
        solver_names = {f.name for f in dataclasses.fields(SolverRecord)}
        known = {k: v for k, v in data.items() if k in names}
        solver = SolverRecord(**{k: data[k] for k in solver_names}) if solver_names <= data.keys() else None
        other = {k: v for k, v in data.items() if k not in names and k not in solver_names}
        try:
            return cls(**known, solver_record=solver, other=other)
        except TypeError as e:
            raise CheckpointError(f"run.json is not a run record of epimech: {e}") from None

    def restart(self, entry: dict[str, Any], *, scene: Scene, ranks: int) -> None:
        """Continue this record in a restart (``entry``: where from, as ``restarts`` lists it)."""
        self.restarts.append({"previous_status": self.status, "previous_t_final": self.t_final, **entry})
        self.ranks, self.scene = ranks, scene.to_dict()
        self.wall_time_before_restart = self.wall_time or 0.0


_NESTED = {"solver_record", "other"}


def read_run_json(out: Path) -> RunRecord:
    """The run.json of run directory ``out`` (a restart continues its record)."""
    try:
        data = json.loads((out / "run.json").read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"'{out / 'run.json'}' cannot be read: {e}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"'{out / 'run.json'}' is not a run record (a JSON object)")
    return RunRecord.from_json(data)
