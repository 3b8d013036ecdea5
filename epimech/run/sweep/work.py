"""The work of a sweep: tasks (a batch of uniform points, or one point), taken by the rank groups
as they become free, each task's rows appended to the table when it finishes.

Uniform points of one :func:`epimech.run.uniform.batch.batch_key` are cut into batches of
``sweep.batch_size`` points (0: each key's points split into 2 batches per rank group, so that
the groups stay busy and a kill loses little); the other points (2D, or all with
``sweep.uniform_runs``) are one task each, run into DIR/points/NNNN by the runner. Tasks are
ordered single points first (the expensive ones) and handed out by an MPI counter on world
rank 0 (``MPI.Win`` fetch-and-add by each group leader: dynamic distribution, no dedicated
master). With ``sweep.continuation`` a batch holds whole lines of the grid along that axis and
steps through them: the points of stage k start from the final M of their line's stage k - 1.
A batch runs on its group leader (a uniform point needs no more than one rank).
"""

from __future__ import annotations

import logging
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.errors import EpimechError
from epimech.run.sweep.table import append_rows, result_columns, series_final, summary_row, table_meta
from epimech.run.uniform.batch import COMPLETED, UniformBatch, batch_key
from epimech.run.uniform.rows import final_rows
from epimech.scene.sweep_file import Sweep

from mpi4py import MPI

log = logging.getLogger(__name__)


@dataclass
class Task:
    """Points run together: ``lines`` of point indices (one point per line unless continuing)."""

    lines: list[list[int]]
    batched: bool

    @property
    def points(self) -> list[int]:
        return [i for line in self.lines for i in line]


class TaskCounter:
    """The index of the next free task, shared by the group leaders (fetch-and-add on rank 0)."""

    def __init__(self, comm: MPI.Comm) -> None:
        self.comm = comm
        self.local = 0
        self.value = np.zeros(1, dtype=np.int64)
        self.win = None
        if comm.size > 1:
            self.win = MPI.Win.Create(self.value if comm.rank == 0 else None, disp_unit=8, comm=comm)

    def next(self) -> int:
        if self.win is None:
            self.local += 1
            return self.local - 1
        one, got = np.ones(1, dtype=np.int64), np.zeros(1, dtype=np.int64)
        self.win.Lock(0)
        self.win.Fetch_and_op(one, got, 0, 0, MPI.SUM)
        self.win.Unlock(0)
        return int(got[0])

    def free(self) -> None:
        if self.win is not None:
            self.win.Free()


class SweepWork:
    """Run a sweep's points into its directory (collective on ``comm``)."""

    def __init__(self, sweep: Sweep, out: Path, comm: MPI.Comm, progress: bool) -> None:
        """``sweep``: a parsed sweep file (:func:`epimech.scene.sweep_file.load_sweep`)."""
        self.sweep, self.out, self.comm, self.progress = sweep, out, comm, progress
        self.groups = comm.size // sweep.ranks_per_point
        self.columns = result_columns(sweep.keys)
        self.meta = table_meta(sweep.keys, sweep.scene, sweep.overrides)
        self.cache: dict = {}  # compiled uniform problems of this group, shared by its points

    def tasks(self, todo: list[int]) -> list[Task]:
        """Single points first, then the batches of each batch key."""
        sweep = self.sweep
        singles: list[Task] = []
        keyed: dict[tuple, list[int]] = {}
        for i in todo:
            key = None if sweep.uniform_runs else batch_key(sweep.scenes[i])
            if key is None:
                singles.append(Task([[i]], False))
            else:
                keyed.setdefault(key, []).append(i)
        batches: list[Task] = []
        for pts in keyed.values():
            lines = self._lines(pts) if sweep.continuation else [[i] for i in pts]
            npts = sum(len(line) for line in lines)
            size = sweep.batch_size or max(1, math.ceil(npts / (2 * self.groups)))
            per = max(1, round(size * len(lines) / npts))  # lines per batch
            batches += [Task(lines[k : k + per], True) for k in range(0, len(lines), per)]
        return singles + batches

    def _lines(self, pts: list[int]) -> list[list[int]]:
        """The points grouped into lines along the continuation key, in grid order along it."""
        sweep = self.sweep
        axis = sweep.continuation
        assert axis is not None  # only called with a continuation key
        order = {v: j for j, v in enumerate(sweep.values[sweep.keys.index(axis)])}
        lines: dict[tuple, list[int]] = {}
        for i in pts:
            p = sweep.points[i]
            lines.setdefault(tuple((k, repr(v)) for k, v in p.items() if k != axis), []).append(i)
        return [sorted(line, key=lambda i: order[sweep.points[i][axis]]) for line in lines.values()]

    def run(self, todo: list[int]) -> None:
        comm = self.comm
        rpp = self.sweep.ranks_per_point
        sub = comm.Split(comm.rank // rpp, comm.rank)
        tasks = self.tasks(todo)
        counter = TaskCounter(comm)
        try:
            while True:
                k = sub.bcast(counter.next() if sub.rank == 0 else None, root=0)
                if k >= len(tasks):
                    break
                t0 = time.perf_counter()
                rows = self._batch(tasks[k]) if tasks[k].batched else self._single(tasks[k].points[0], sub)
                if sub.rank == 0:
                    append_rows(self.out, rows, self.columns, self.meta)
                if comm.rank == 0 and self.progress:
                    failed = sum(r["status"] != "completed" for r in rows)
                    log.info(
                        "task %d of %d (%d point(s)%s, %d failed) done in %.3g s",
                        k + 1,
                        len(tasks),
                        len(rows),
                        ", batched" if tasks[k].batched else "",
                        failed,
                        time.perf_counter() - t0,
                    )
        finally:
            comm.barrier()
            counter.free()
            sub.Free()

    def _single(self, i: int, sub: MPI.Comm) -> list[dict[str, Any]]:
        """One point as a normal run into DIR/points/NNNN (a resumed point starts that directory afresh)."""
        from epimech.run.runner import run_loaded

        run_dir = self.out / "points" / f"{i:04d}"
        if sub.rank == 0 and run_dir.exists():
            shutil.rmtree(run_dir)
        sub.barrier()
        started = time.perf_counter()
        status, error = "completed", None
        try:
            run_loaded(self.sweep.scenes[i], run_dir, progress=False, comm=sub, quiet=True, cache=self.cache)
        except EpimechError as e:
            status, error = "failed", str(e)
        sub.barrier()
        if sub.rank:
            return []
        final = series_final(run_dir)
        return [summary_row(i, self.sweep.points[i], final, status, error, time.perf_counter() - started)]

    def _batch(self, task: Task) -> list[dict[str, Any]]:
        """A batch on the group leader; with continuation, stage by stage along the lines."""
        if self.comm.Get_rank() % self.sweep.ranks_per_point:
            return []
        sweep = self.sweep
        rows: list[dict[str, Any]] = []
        previous: dict[int, np.ndarray] = {}  # line -> final M of its last point, if completed
        for stage in range(max(len(line) for line in task.lines)):
            members = [(j, line[stage]) for j, line in enumerate(task.lines) if len(line) > stage]
            pts = [i for _, i in members]
            scenes = [sweep.scenes[i] for i in pts]
            initial = None
            if previous:
                M0 = [s.model.M0 for s in scenes]
                initial = np.array([previous.get(j, [m0, 0.0, m0]) for (j, _), m0 in zip(members, M0, strict=True)])
            started = time.perf_counter()
            try:
                batch = UniformBatch(scenes, self.cache, initial=initial).run()
            except EpimechError as e:
                rows += [summary_row(i, sweep.points[i], None, "failed", str(e), 0.0) for i in pts]
                continue
            wall = (time.perf_counter() - started) / len(pts)
            for (j, i), final, st, m in zip(members, final_rows(batch), batch.status, batch.m_n, strict=True):
                rows.append(summary_row(i, sweep.points[i], final, final["status"], final["error"], wall))
                if st == COMPLETED:
                    previous[j] = m.copy()
                else:
                    previous.pop(j, None)
        return rows
