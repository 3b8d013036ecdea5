"""Bad input gets a clear error that names the problem, and no output is lost."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from runs import expression_operations, operation_nodes, run_raw, stretch_scene

from epimech.run.output.writers import OutputError
from epimech.scene.schema import SceneError, load_scene, schema_markdown
from geometry import GeometryError

ROOT = Path(__file__).resolve().parents[1]


def test_unknown_key_is_named():
    with pytest.raises(SceneError, match=r"unknown key 'model\.etaa'"):
        load_scene(raw={"model": {"etaa": 1.0}})
    with pytest.raises(SceneError, match=r"unknown section '\[modle\]'"):
        load_scene(raw={"modle": {}})
    with pytest.raises(SceneError, match=r"unknown key 'time\.dtt'"):
        load_scene(raw={}, overrides=["time.dtt=0.1"])


@pytest.mark.parametrize(
    "key,value,pattern",
    [
        ("eta", -1.0, r"'model\.eta' = -1\.0 is not physical"),
        ("eta1", 0.0, r"'model\.eta1' = 0\.0 is not physical"),
        ("M0", -0.1, r"'model\.M0'"),
        ("eta", "fast", r"'model\.eta' = 'fast': unknown name\(s\) \['fast'\]"),
        ("eta", {"hinge": "fast"}, r"'model\.eta\.hinge' = 'fast': a region table maps region names to numbers"),
    ],
)
def test_non_physical_parameter_is_named(key, value, pattern):
    with pytest.raises(SceneError, match=pattern):
        load_scene(raw={"model": {key: value}})


def test_bad_values_are_named():
    with pytest.raises(SceneError, match=r"'time\.scheme' = 'rk4'"):
        load_scene(raw={"time": {"scheme": "rk4"}})
    with pytest.raises(SceneError, match=r"'time\.dt' = -0\.1: must be > 0"):
        load_scene(raw={"time": {"dt": -0.1}})
    with pytest.raises(SceneError, match=r"boundary\[0\] \('top'\)\.value must be a list of 2"):
        load_scene(raw={"boundary": [{"name": "top", "type": "velocity", "value": [1.0]}]})


def test_missing_boundary_tag_is_named(tmp_path):
    raw = stretch_scene(nx=1, t_end=0.02)
    raw["boundary"] = [{"name": "hinge", "type": "velocity", "value": [0.0, 0.0]}]
    with pytest.raises(GeometryError, match=r"no boundary named 'hinge'"):
        run_raw(raw, tmp_path / "x")


def test_unknown_expression_name_is_named():
    raw = {
        "geometry": {"nx": 1, "ny": 1},
        "time": {"t_end": 0.02},
        "boundary": [{"name": "left", "type": "velocity", "value": ["2 * z", 0.0]}],
    }
    with pytest.raises(SceneError, match=r"boundary\[0\] \('left'\)\.value\[0\].*unknown name\(s\) \['z'\]"):
        load_scene(raw=raw)  # when the scene is loaded, before any mesh is built


def test_existing_output_folder_is_not_overwritten(tmp_path):
    out = tmp_path / "run"
    run_raw(stretch_scene(nx=1, t_end=0.04), out)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(OutputError, match=r"already exists.*--force"):
        run_raw(stretch_scene(nx=1, t_end=0.08), out)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_cli_reports_errors_without_traceback(tmp_path):
    scene = tmp_path / "bad.toml"
    scene.write_text("[model]\neta = -2.0\n")
    r = subprocess.run(
        [sys.executable, "-m", "epimech.cli", "run", str(scene), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert "'model.eta' = -2.0 is not physical" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_scene_docs_are_in_sync_with_schema():
    assert (ROOT / "docs" / "scene.md").read_text().strip() == schema_markdown().strip(), (
        "regenerate with: python -m epimech.scene > docs/scene.md"
    )


def test_demo_scenes_validate():
    for path in sorted((ROOT / "demos" / "scenes").glob("*.toml")):
        load_scene(path)


def test_diverging_newton_is_named_and_outputs_kept(tmp_path):
    """A Newton solve that cannot converge: dt is halved max_cutbacks times, then a named error."""
    import json

    import h5py

    from epimech.run.stepping.loop import SimulationError

    raw = stretch_scene(nx=1, t_end=0.1)
    raw["solver"] = {"petsc_options": {"snes_max_it": 1}}
    raw["time"]["max_cutbacks"] = 2
    with pytest.raises(
        SimulationError,
        match=r"Newton \(SNES\) did not converge \(DIVERGED_MAX_IT: no convergence "
        r"within snes_max_it iterations; 1 iterations\) at t = 0 with "
        r"dt = 0\.005 after 2 cut-backs",
    ):
        run_raw(raw, tmp_path / "x")
    info = json.loads((tmp_path / "x" / "run.json").read_text())
    assert info["status"] == "failed" and "did not converge" in info["error"]
    with h5py.File(tmp_path / "x" / "series.h5") as f:
        assert f["t"].shape == (1,)  # the initial state written before the failure is kept


def test_cutback_recovers_and_grows_back():
    from epimech.run.stepping.control import StepControl
    from epimech.scene.schema import TimeConfig

    i = np.zeros(1, dtype=int)
    c = StepControl([TimeConfig(dt=0.1, t_end=1.0, max_cutbacks=2)], [[0.25]])

    def at(t):
        return np.array([t])

    assert c.propose(i, at(0.0))[0] == 0.1
    assert c.propose(i, at(0.2))[0] == pytest.approx(0.05)  # clipped to the breakpoint
    assert c.reject(i, at(0.0), at(0.1), ["x"]) == {} and c.dt[0] == 0.05
    c.accept(i, at(0.0), at(0.05))
    assert c.propose(i, at(0.05))[0] == pytest.approx(0.1)
    assert c.at_breakpoint(i, at(0.25))[0] and not c.at_breakpoint(i, at(0.5))[0]
    c.reject(i, at(0.1), at(0.1), ["x"])
    c.reject(i, at(0.1), at(0.05), ["x"])
    assert "after 2 cut-backs" in c.reject(i, at(0.1), at(0.025), ["x"])[0]


def test_padded_breakpoints_are_not_breakpoints():
    """Points of one controller with 0 and 2 breakpoints: the padding of the shorter list is never
    hit (a batched BDF2 point without breakpoints once lost its history after every step)."""
    from epimech.run.stepping.control import StepControl
    from epimech.scene.schema import TimeConfig

    tc = TimeConfig(dt=0.1, t_end=1.0)
    c = StepControl([tc, tc], [[], [0.3, 0.6]])
    idx = np.arange(2)
    for t in (0.1, 0.3, 0.6, 0.9):
        assert list(c.at_breakpoint(idx, np.array([t, t]))) == [False, t in (0.3, 0.6)]


@pytest.mark.parametrize(
    "raw,pattern",
    [
        ({"time": {"dt": "fast"}}, r"'time\.dt' must be a number, got 'fast'"),
        ({"geometry": {"nx": 2.5}}, r"'geometry\.nx' must be an integer, got 2\.5"),
        ({"solver": {"reuse_jacobian": 1}}, r"'solver\.reuse_jacobian' must be true/false or a string, got 1"),
        ({"solver": {"reuse_jacobian": "yes"}}, r"'solver\.reuse_jacobian' = 'yes': expected true, false or 'auto'"),
        ({"boundary": [{"name": "top", "typ": "free"}]}, r"unknown key 'boundary\[0\]\.typ'"),
        ({"boundary": [{"type": "free"}]}, r"'boundary\[0\]' needs a 'name'"),
        ({"model": {"eta": "2 * pi - 7"}}, r"'model\.eta' = -0\.7168.* is not physical"),
    ],
)
def test_wrong_type_or_key_is_named(raw, pattern):
    with pytest.raises(SceneError, match=pattern):
        load_scene(raw=raw)


def test_sections_are_frozen_keyword_only_dataclasses_and_the_docs_come_from_them():
    import dataclasses

    from epimech.physics.parameters import PARAMETER_NAMES
    from epimech.scene import Scene
    from epimech.scene.schema import SCHEMA, SECTIONS

    scene = load_scene(raw={})
    assert dataclasses.is_dataclass(scene) and type(scene).__dataclass_params__.frozen
    for section, attr, cls in SECTIONS:
        params = cls.__dataclass_params__
        assert params.frozen and params.kw_only, cls
        names = [f.name for f in dataclasses.fields(cls)]
        assert list(SCHEMA[section]) == names  # one declaration: the fields
        for name in names:
            assert f"| `{name}` |" in schema_markdown()
        value = getattr(scene, attr)
        assert isinstance(value, tuple if section == "boundary" else cls)
    with pytest.raises(dataclasses.FrozenInstanceError):
        scene.time.dt = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        type(scene.time)(1.0)  # keyword-only
    model_fields = [f.name for f in dataclasses.fields(type(scene.model))]
    assert tuple(model_fields[: len(PARAMETER_NAMES)]) == PARAMETER_NAMES
    assert set(model_fields[len(PARAMETER_NAMES) :]) == {"energy", "hexagon_factor", "incompressible", "formulation"}
    assert Scene is type(scene)


def test_typed_sections_and_the_resolved_dict_agree():
    """to_dict() (run.json, checkpoints) is the validated table, and the typed sections hold its values."""
    from epimech.scene.schema import apply_overrides, read_toml, validate

    for path in sorted((ROOT / "demos" / "scenes").glob("*.toml")):
        scene = load_scene(path, overrides=["time.dt=0.02"])
        expected = validate(apply_overrides(read_toml(path, "scene", SceneError), ["time.dt=0.02"]))
        assert scene.to_dict() == expected
        assert scene.time.as_table() == expected["time"] and scene.time.dt == 0.02
        raw = scene.to_dict()
        raw["boundary"] = [{k: v for k, v in b.items() if v is not None} for b in raw["boundary"]]  # TOML has no None
        assert load_scene(raw=raw) == dataclasses_replace_path(scene)
        for b, d in zip(scene.boundaries, expected["boundary"], strict=True):
            assert (b.name, b.type) == (d["name"], d["type"])
            assert b.value == (None if d["value"] is None else tuple(d["value"]))


def dataclasses_replace_path(scene):
    import dataclasses

    return dataclasses.replace(scene, path=None, overrides=())


def test_choice_lists_come_from_their_owners():
    from epimech.discretisation.forms.formulations import FORMULATIONS
    from epimech.discretisation.forms.schemes import SCHEME_TABLE, SCHEMES
    from epimech.discretisation.solvers.linear_solvers import LINEAR_SOLVERS
    from epimech.scene.loadings import LOADINGS
    from epimech.scene.schema import SCHEMA

    assert SCHEMA["time"]["scheme"].choices is SCHEMES
    assert tuple(SCHEME_TABLE) == SCHEMES and all(s.name == k for k, s in SCHEME_TABLE.items())
    assert SCHEMA["solver"]["linear"].choices is LINEAR_SOLVERS
    assert SCHEMA["model"]["formulation"].choices is FORMULATIONS
    assert SCHEMA["loading"]["type"].choices == tuple(LOADINGS)


def test_loadings_are_typed_and_dolfinx_free():
    """The scene layer describes a loading with numbers and functions of t; no dolfinx is imported."""
    import math

    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, epimech.scene.loadings, epimech.scene; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dolfinx', 'petsc4py')))",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert r.stdout.strip() == "[]"

    from epimech.scene import BoundaryConfig
    from epimech.scene.loadings import make_loading, merged_boundaries

    scene = load_scene(raw={"loading": {"type": "stretch", "rate": 2.0, "ratio": 4.0}})
    ld = make_loading(loading=scene.loading)
    t_stop = math.log(4.0) / 2.0
    assert ld.breakpoints == (pytest.approx(t_stop),)
    assert ld.values(0.5 * t_stop) == {"lam": 2.0} and ld.values(t_stop) == {"lam": 2.0}
    assert ld.values(1.01 * t_stop) == {"lam": 0.0}
    assert all(isinstance(b, BoundaryConfig) for b in ld.boundaries)
    with pytest.raises(SceneError, match=r"boundary 'top' is set by loading.type = 'stretch' and again"):
        merged_boundaries(ld, (BoundaryConfig(name="top", type="free"),), "stretch")
    shear = make_loading(loading=load_scene(raw={"loading": {"type": "shear", "sigma_b": 0.3}}).loading)
    assert shear.values(7.0) == {"sigma_b": 0.3} and shear.periodic_x
    # a loading's constants are known to the scene's expressions at load time
    load_scene(raw={"loading": {"type": "shear"}, "model": {"zetaQ": "sigma_b * 2"}})
    with pytest.raises(SceneError, match=r"unknown name\(s\) \['lam'\]"):
        load_scene(raw={"loading": {"type": "shear"}, "model": {"zetaQ": "lam"}})


@pytest.mark.parametrize(
    "value,pattern",
    [
        ("9**9**9", r"9 \*\* 9 \*\* 9: OverflowError"),
        ("x * 9**9**9", r"OverflowError"),
        ("1e308 * 10", r"overflows"),
        ("1e400", r"the constant inf is not finite"),
        ("exp(1000)", r"exp\(1000\): OverflowError"),
        ("sqrt(-1)", r"math domain error"),
        ("(-8) ** (1/3)", r"not a real number"),
        ("1 / 0", r"ZeroDivisionError"),
        ("1" + "+1" * 3000, r"longer than 4000 characters"),
        ("sin(" * 70 + "1" + ")" * 70, r"nested deeper than 64 levels"),
        ("-" * 100 + "1", r"nested deeper than 64 levels"),
        ("'a'", r"'a' is not a number"),
        ("sin", r"the function 'sin' is used as a value"),
        ("x(1)", r"can be called"),
        ("sin(1, 2)", r"TypeError"),
        ("lt(x, 1)", r"not a scalar expression"),
    ],
)
def test_unbounded_or_invalid_expression_is_refused_fast(value, pattern):
    """Constant arithmetic is done in floats, with limits: an error naming the key after bounded work,
    at most one operation per operator or call of the expression and none on Python ints
    (``expression_operations``); a text over the length or depth limits is refused before any
    evaluation."""
    with expression_operations() as seen, pytest.raises(SceneError, match=r"'model\.eta' = .*" + pattern):
        load_scene(raw={"model": {"eta": value}})
    if "longer than" in pattern or "nested deeper" in pattern:
        assert seen == []
    else:
        assert len(seen) <= operation_nodes(value), seen


def _float_keys() -> list[tuple[str, str, bool]]:
    from epimech.scene.schema import ARRAY_SECTIONS, SCHEMA

    return [
        (section, name, spec.infinite)
        for section, keys in SCHEMA.items()
        if section not in ARRAY_SECTIONS
        for name, spec in keys.items()
        if float in spec.types
    ]


@pytest.mark.parametrize("section,name,infinite", _float_keys())
def test_every_float_key_refuses_nan_and_undocumented_inf(section, name, infinite):
    from epimech.scene.schema import SCHEMA

    for bad in ("nan", "-inf") + (() if infinite else ("inf",)):
        with pytest.raises(SceneError, match=rf"'{section}\.{name}' = .*(finite|NaN)"):
            load_scene(raw={}, overrides=[f"{section}.{name}={bad}"])
    if infinite:  # a documented inf: its meaning is in the key's doc
        assert "inf" in SCHEMA[section][name].doc
        load_scene(raw={}, overrides=[f"{section}.{name}=inf"])


def test_inf_in_tables_lists_and_boundary_values_is_refused():
    with pytest.raises(SceneError, match=r"'model\.eta' = inf"):
        load_scene(raw={"model": {"eta": {"tissue": float("inf")}}})
    with pytest.raises(SceneError, match=r"'time\.breakpoints\[0\]' = inf"):
        load_scene(raw={"time": {"breakpoints": [float("inf")]}})
    with pytest.raises(SceneError, match=r"boundary\[0\] \('left'\)\.value\[1\] = nan"):
        load_scene(raw={"boundary": [{"name": "left", "type": "velocity", "value": [0.0, float("nan")]}]})
    with pytest.raises(SceneError, match=r"'signal\.phi' = inf"):
        load_scene(raw={"signal": {"phi": float("inf")}})
    with pytest.raises(SceneError, match=r"too large for a floating-point number"):
        load_scene(raw={}, overrides=["time.dt=" + "9" * 400])


def test_mu1_different_from_mu2_is_refused_with_the_reason():
    with pytest.raises(SceneError, match=r"'model\.mu1' = 1\.0 != 'model\.mu2' = 0\.0: Onsager reciprocity of chi\^ss"):
        load_scene(raw={"model": {"mu1": 1.0}})
    with pytest.raises(SceneError, match=r"Onsager reciprocity"):
        load_scene(raw={"model": {"mu1": "x", "mu2": "y"}})
    for same in (
        {"mu1": 0.5, "mu2": "1 / 2"},
        {"mu1": "x", "mu2": "x"},
        {"mu1": {"tissue": 1.0}, "mu2": {"tissue": 1.0}},
    ):
        load_scene(raw={"model": same})


ENERGIES_PY = """
import ufl
from epimech.physics.energy import perimeter_isotropic


def isotropic(M, c):  # Eq. 7, typed again: F = (gamma0 L / 2 + kappa0 L^2 / 2) / A
    L = perimeter_isotropic(M)
    return (0.5 * c["gamma0"] * L + 0.5 * c["kappa0"] * L * L) / (3.141592653589793 * ufl.sqrt(ufl.det(M)))


def anisotropic(M, c):
    return M[0, 0] ** 2 + ufl.tr(M)


def matrix(M, c):
    return M


def number(M, c):
    return 1.0


def constant(M, c):
    return ufl.as_ufl(2.0)


def needs_K(M, c):
    return c.K * ufl.tr(M)
"""


@pytest.mark.parametrize(
    "spec,pattern",
    [
        ("os:system", r"F\(M, c\) fails .*TypeError"),
        ("user_energies_x:anisotropic", r"2 \(dF/dM\) M is not symmetric"),
        ("user_energies_x:matrix", r"fails .*shape \(2, 2\), not a scalar"),
        ("user_energies_x:number", r"fails .*returns float, not a UFL expression"),
        ("user_energies_x:constant", r"does not depend on M"),
        ("user_energies_x:needs_K", r"fails .*NoneType"),
        ("user_energies_x:absent", r"cannot import 'absent'"),
        ("no_such_module_x:f", r"cannot import 'f' from 'no_such_module_x' \(ModuleNotFoundError"),
        ("math:pi", r"is not callable"),
    ],
)
def test_user_energy_is_checked_when_the_scene_is_loaded(tmp_path, monkeypatch, spec, pattern):
    (tmp_path / "user_energies_x.py").write_text(ENERGIES_PY)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(SceneError, match=rf"model\.energy = '{spec}'.*{pattern}"):
        load_scene(raw={"model": {"energy": spec}})


def test_a_checked_user_energy_runs_as_the_built_in_one(tmp_path, monkeypatch):
    (tmp_path / "user_energies_y.py").write_text(ENERGIES_PY)
    monkeypatch.syspath_prepend(str(tmp_path))
    import h5py

    ov = ["solver.kind=uniform", "time.t_end=2", "signal.phi=0.7"]
    out = {}
    for energy in ("isotropic", "user_energies_y:isotropic"):
        from epimech.run.runner import run_loaded

        d = tmp_path / energy.replace(":", "_")
        run_loaded(load_scene("demos/scenes/contraction_elongation.toml", [*ov, f'model.energy="{energy}"']), d)
        with h5py.File(d / "series.h5") as f:
            out[energy] = f["M"][:]
    assert abs(out["isotropic"][-1] - out["isotropic"][0]).max() > 1e-3  # the shape changed
    assert abs(out["isotropic"] - out["user_energies_y:isotropic"]).max() < 1e-12


def test_an_absurd_number_of_fixed_steps_is_refused():
    with pytest.raises(SceneError, match=r"'time\.t_end' / 'time\.dt' = 1e\+300 / 0\.01: more than 1e\+09 steps"):
        load_scene(raw={"time": {"t_end": 1e300}})
    load_scene(raw={"time": {"t_end": 1e300, "adaptive": True}})  # the adaptive step is not fixed


def test_file_names_the_os_cannot_open_are_refused_with_a_short_message():
    with pytest.raises(SceneError, match=r"'geometry\.file' = 'a+\.\.\. \(5002 characters\): file name too long"):
        load_scene(raw={"geometry": {"shape": "file", "file": "a" * 5000}})
    with pytest.raises(SceneError, match=r"'initial\.file' = 'x\\x00': a file name cannot contain a NUL"):
        load_scene(raw={"initial": {"M": "file", "file": "x\x00"}})
