"""The fast, seeded subset of the scene fuzzer (benchmarks/fuzz_scene.py; docs/robustness.md): random
well-typed, ill-typed and extreme values of every scene key, alone and in combinations, are refused with
an EpimechError that names a key they set, or run on the uniform path to a finite SPD M or a named stop;
never a traceback, a hang, a NaN in a completed run, or a changed earlier output."""

from __future__ import annotations

import re

import pytest
from runs import expression_operations, load_benchmark

pytest.importorskip("hypothesis")

fz = load_benchmark("fuzz_scene")

#: a case still running after this long (outside form compilation) is a hang: a guard against a case
#: that never ends, not a bound on how fast one runs (the runs' work is bounded by fuzz_scene.MAX_STEPS
#: steps on the uniform path; a loaded machine may take seconds for one)
HANG_SECONDS = 600.0


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    import logging

    logging.getLogger("epimech").setLevel(logging.CRITICAL)
    return fz.fuzz(100, seed=16, work=tmp_path_factory.mktemp("fuzz"), timeout=HANG_SECONDS)


def test_no_case_gets_through_unnamed(results):
    bad = [(r.outcome, r.violation, repr(r.settings)[:200]) for r in results if r.violation]
    assert not bad, bad
    assert len(results) == 100


def test_the_subset_reaches_every_outcome_class_that_is_not_a_violation(results):
    """The property is not vacuous: cases are refused (at load), and others run to completion."""
    outcomes = {r.outcome for r in results}
    assert {"refused", "completed"} <= outcomes
    assert outcomes <= {"refused", "completed", "stopped", "not run"}


@pytest.mark.parametrize(
    "table,pattern,operations",
    [
        ({"model": {"eta": "9**9**9"}}, r"model\.eta.*OverflowError", 2),
        ({"loading": {"rate": float("inf")}}, r"loading\.rate.*finite", 0),
        ({"time": {"t_end": float("inf")}}, r"time\.t_end.*finite", 0),
        ({"model": {"energy": "os:system"}}, r"model\.energy = 'os:system'.*TypeError", 0),
        ({"model": {"mu1": 0.5}}, r"model\.mu1.*Onsager", 0),
    ],
)
def test_the_issue_cases_are_refused_by_name_fast(tmp_path, table, pattern, operations):
    """Refused at load, by name, after bounded work: at most ``operations`` float operations of the
    expression evaluator (the scene's own values are numbers), none on Python ints."""
    with expression_operations() as seen:
        r = fz.run_case("stretch_relaxation", table, tmp_path, timeout=HANG_SECONDS)
    assert r.outcome == "refused" and not r.violation, (r.outcome, r.violation, r.message)
    assert len(seen) <= operations, seen
    assert re.search(pattern, r.message), r.message


def test_the_classifier_sees_a_nan_in_a_completed_run(tmp_path):
    """The property can fail: a series with NaN is a violation of a completed run."""
    import h5py
    import numpy as np

    out = tmp_path / "run"
    out.mkdir()
    with h5py.File(out / "series.h5", "w") as f:
        f["M"] = np.array([[1.0, 0.0, 1.0], [np.nan, 0.0, 1.0]])
        f["min_eig_M"] = np.array([1.0, np.nan])
    assert fz._check_run(out) == "completed with NaN/Inf in series.h5"
    assert not fz._names_a_key("'time.dt' = nan: must be a finite number", {"model": {"eta": 1.0}})
    assert fz._names_a_key("'model.eta' = inf: must be finite", {"model": {"eta": 1.0}})
