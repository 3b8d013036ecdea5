"""Scenes: a TOML file (+ the geometry it names) turned into a typed, validated :class:`Scene`.

Each TOML section is a frozen, keyword-only dataclass (``GeometryConfig``, ``ModelConfig``, ...)
whose fields are declared once with :func:`epimech.scene.keys.key` (type, default, documentation,
choices, check); :data:`SCHEMA` and ``docs/scene.md`` (``python -m epimech.scene``) are read
from those fields, and a test keeps the docs in sync. Loading a scene validates it completely, once:
an unknown section or key, a value of the wrong type, or a non-physical parameter is a
:class:`SceneError` that names ``section.key``.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from epimech.errors import EpimechError
from epimech.physics.energy import ENERGIES, EnergyError, check_energy
from epimech.physics.parameters import (
    INVERSE_COEFFICIENTS,
    PARAMETER_BY_NAME,
    PARAMETER_NAMES,
    PARAMETERS,
    ParameterError,
    check_parameter,
    check_reciprocity,
)
from epimech.scene.choices import (
    CONDENSED_SOLVERS,
    FORMULATIONS,
    FRAMES,
    GEOMETRY_SHAPES,
    LINEAR_SOLVERS,
    M_FAMILIES,
    SCHEMES,
    SOLVER_KINDS,
)
from epimech.scene.expressions import FIELD_NAMES, ExpressionError, check_expression, names_in, to_ufl
from epimech.scene.keys import (
    BOUNDARY_TYPES,
    REQUIRED,
    BoundaryConfig,
    Key,
    SceneError,
    Section,
    gt_one,
    key,
    nonneg,
    path_name,
    positive,
    section_from_table,
    section_keys,
    section_to_table,
    unit_interval,
    validate_table,
)
from epimech.scene.loadings import LoadingConfig, loading_constant_names

__all__ = [
    "ARRAY_SECTIONS",
    "BOUNDARY_TYPES",
    "SCHEMA",
    "SECTIONS",
    "BoundaryConfig",
    "DiscretisationConfig",
    "GeometryConfig",
    "InitialConfig",
    "Key",
    "LoadingConfig",
    "ModelConfig",
    "OutputConfig",
    "Scene",
    "SceneError",
    "SceneMeta",
    "SignalConfig",
    "SolverConfig",
    "TimeConfig",
    "load_scene",
    "schema_markdown",
]

#: What a spatially varying scene value may be (docs/geometry.md): a number, an expression of
#: x, y (evaluation configuration), X, Y (initial positions) and t, or a table region -> number.
FIELD_DOC = (
    "; a number, an expression of x, y, X, Y, t, or a table {region = number} (unlisted regions take the default)"
)

#: A model coefficient or the signal angle: a number, an expression string or a region table.
FieldValue = float | str | Mapping[str, float]


@dataclass(frozen=True, kw_only=True)
class SceneMeta(Section):
    """The ``[scene]`` section."""

    name: str = key("", "a label stored in run.json")
    description: str = key("", "free text stored in run.json")


@dataclass(frozen=True, kw_only=True)
class GeometryConfig(Section):
    """The ``[geometry]`` section: the domain ``geometry.build_domain`` makes."""

    shape: str = key(
        "rectangle",
        "domain: 'rectangle' (boundaries left, right, bottom, top; region "
        "tissue), 'channel' (the same, gmsh-meshed: walls bottom/top, ends left/right), 'ellipse' "
        "(axes length x height, centred at 0; boundary 'boundary'), 'disk' (radius), 'wing' (regions "
        "hinge, blade; boundaries hinge_end, distal, anterior, posterior) or 'file' (a gmsh .msh "
        "with named physical groups); see docs/geometry.md",
        choices=GEOMETRY_SHAPES,
    )
    mesher: str = key(
        "auto",
        "'structured' (builtin crossed/left/right triangles, rectangle only), "
        "'gmsh' (unstructured); 'auto': structured for the rectangle, gmsh otherwise",
        choices=("auto", "structured", "gmsh"),
    )
    length: float = key(
        1.0,
        "size along x (L0): rectangle/channel length, ellipse x-axis, wing blade length (hinge junction to distal tip)",
        check=positive,
    )
    height: float = key(1.0, "size along y: rectangle/channel height, ellipse y-axis, wing blade width", check=positive)
    nx: int = key(16, "cells along x (structured rectangle)", check=positive)
    ny: int = key(16, "cells along y (structured rectangle)", check=positive)
    diagonal: str = key(
        "crossed", "triangulation of the structured rectangle's squares", choices=("left", "right", "crossed")
    )
    radius: float = key(0.5, "disk radius", check=positive)
    hinge_length: float = key(0.25, "wing: length of the hinge region (proximal to x = 0)", check=positive)
    hinge_width: float = key(0.3, "wing: width of the hinge (< height)", check=positive)
    tip_length: float = key(
        0.3, "wing: length of the rounded distal tip (< length); its arc is the 'distal' boundary", check=positive
    )
    mesh_size: float = key(0.0, "gmsh target element size (0: max(length, height)/20, disk: radius/10)", check=nonneg)
    refine: tuple[str, ...] = key([], "gmsh: names of boundaries near which elements have size refine_size")
    refine_size: float = key(0.0, "element size at the refined boundaries (0: mesh_size/4)", check=nonneg)
    refine_distance: float = key(
        0.0,
        "distance from the refined boundaries within which refine_size "
        "holds (growing back to mesh_size over the same distance; 0: 4 refine_size)",
        check=nonneg,
    )
    file: str = key(
        "",
        "shape = 'file': path of a gmsh .msh file (relative to the scene file) whose "
        "physical groups name the regions (surfaces) and boundaries (curves)",
        check=path_name,
    )


def param(name: str) -> Any:
    """The field of the model parameter ``name`` (physics.parameters.PARAMETERS: default, doc)."""
    p = PARAMETER_BY_NAME[name]
    if name == "M0":  # an initial condition: a number only
        return key(p.default, p.doc, types=(float,))
    return key(p.default, p.doc + FIELD_DOC, types=(float, str, dict), infinite=name in INVERSE_COEFFICIENTS)


@dataclass(frozen=True, kw_only=True)
class ModelConfig(Section):
    """The ``[model]`` section: one field per parameter of physics.parameters.PARAMETERS, then the flags."""

    K: FieldValue = param("K")
    A0: FieldValue = param("A0")
    gamma0: FieldValue = param("gamma0")
    kappa0: FieldValue = param("kappa0")
    M0: float = param("M0")
    eta: FieldValue = param("eta")
    eta_bulk: FieldValue = param("eta_bulk")
    mu: FieldValue = param("mu")
    mu1: FieldValue = param("mu1")
    mu2: FieldValue = param("mu2")
    nu1: FieldValue = param("nu1")
    nu2: FieldValue = param("nu2")
    nu3: FieldValue = param("nu3")
    eta1: FieldValue = param("eta1")
    eta2: FieldValue = param("eta2")
    zeta1: FieldValue = param("zeta1")
    zeta2: FieldValue = param("zeta2")
    beta2: FieldValue = param("beta2")
    zetaQ: FieldValue = param("zetaQ")
    betaQ: FieldValue = param("betaQ")
    xi: FieldValue = param("xi")
    dmu: FieldValue = param("dmu")
    energy: str = key(
        "isotropic",
        "energy density F(M): 'isotropic' (Eq. 7), 'euler2' "
        "(2nd-order Euler perimeter, Eq. A8), 'exact' (exact ellipse perimeter) or 'module:function'",
    )
    hexagon_factor: bool = key(False, "multiply the euler2 perimeter by c_h = (2 sqrt 3 / pi)^(1/2)")
    incompressible: bool = key(
        True,
        "div v = 0 enforced by a pressure p (SI, 'Incompressible case'); false: compressible, area elasticity K, no p",
    )
    formulation: str = key(
        "direct",
        "shape unknown: 'direct' (M itself, Eq. 2) or 'log' "
        "(log-conformation psi = log M, M = exp(psi): SPD by construction); see "
        "docs/robustness.md",
        choices=FORMULATIONS,
    )

    def coefficient_values(self) -> dict[str, FieldValue]:
        """The coefficients by parameter name (numbers, expression strings or region tables), without the flags."""
        return {name: getattr(self, name) for name in PARAMETER_NAMES}


@dataclass(frozen=True, kw_only=True)
class SignalConfig(Section):
    """The ``[signal]`` section: the direction of the signal tensor Q (Eqs. 22-23)."""

    phi: FieldValue = key(
        math.pi / 2,
        "direction angle of the signal n = (cos phi, sin phi) that orients zetaQ, betaQ (Eqs. 22-23)" + FIELD_DOC,
        types=(float, str, dict),
    )


@dataclass(frozen=True, kw_only=True)
class InitialConfig(Section):
    """The ``[initial]`` section: the initial shape tensor."""

    M: str = key(
        "isotropic",
        "initial shape tensor: 'isotropic' (M = model.M0 I) or 'file' (point "
        "samples in initial.file, interpolated linearly; format in docs/geometry.md)",
        choices=("isotropic", "file"),
    )
    file: str = key(
        "",
        "initial.M = 'file': HDF5 file with datasets points (n, 2) and M (n, 3) = "
        "(Mxx, Mxy, Myy), or an XDMF file with a nodal field M (last time), relative to the "
        "scene file",
        check=path_name,
    )


@dataclass(frozen=True, kw_only=True)
class TimeConfig(Section):
    """The ``[time]`` section: the time interval, the scheme and the step control."""

    t_end: float = key(1.0, "end time (units of the scene, tau_r = 1 in the demos)", check=positive)
    dt: float = key(0.01, "time step (the initial one where it adapts)", check=positive)
    scheme: str = key(
        "midpoint",
        "'midpoint' (implicit midpoint: 2nd order, keeps det M in "
        "incompressible flow), 'bdf2' (variable-step BDF2, first step BE) or 'backward_euler'",
        choices=SCHEMES,
    )
    breakpoints: tuple[float, ...] = key([], "times that steps end on exactly (e.g. where an expression of t switches)")
    max_cutbacks: int = key(
        6,
        "how many times in a row a step whose Newton solve fails, or whose end state fails the checks "
        "(M not SPD, NaN in M, an inverted cell), is retried with dt/2",
        check=nonneg,
    )
    adaptive: bool = key(
        False,
        "adapt dt to a local error estimate (Milne's device: the step against a "
        "polynomial extrapolation of the last states; docs/verification.md); dt is the first step",
    )
    tolerance: float = key(
        1e-4,
        "adaptive: local error per step allowed, relative to the largest nodal value of M and of the node positions",
        check=positive,
    )
    dt_min: float = key(1e-8, "adaptive: smallest step before the run stops", check=positive)
    dt_max: float = key(math.inf, "adaptive: largest step (inf: no limit)", check=positive, infinite=True)
    growth: float = key(2.0, "adaptive: largest factor between successive steps", check=gt_one)
    steady_tol: float = key(
        0.0,
        "stop before t_end once max |M(t+dt) - M(t)| / (dt |M|) < steady_tol (a steady state; 0: always run to t_end)",
        check=nonneg,
    )


@dataclass(frozen=True, kw_only=True)
class DiscretisationConfig(Section):
    """The ``[discretisation]`` section: frame, elements and quadrature."""

    frame: str = key(
        "lagrangian",
        "'lagrangian': the mesh moves with v (no advection term); "
        "'eulerian': fixed mesh, M advected with SUPG stabilisation and a weak upwind inflow "
        "condition",
        choices=FRAMES,
    )
    inflow_M: str = key(
        "uniform",
        "Eulerian frame: M carried in where v.n < 0: 'uniform' (the "
        "state of the same loading solved as a uniform field, step by step) or 'initial' (M0 I)",
        choices=("uniform", "initial"),
        renamed={"homogeneous": "uniform"},
    )
    supg: float = key(
        1.0,
        "Eulerian frame: SUPG parameter scale (tau = supg / sqrt((2/dt)^2 + (2|v|/h)^2)); 0 switches stabilisation off",
        check=nonneg,
    )
    v_degree: int = key(
        2,
        "Lagrange degree of v; p has one degree less (Taylor-Hood P2-P1 or P3-P2). "
        "P3 makes grad v third-order accurate, so that M in P2 converges faster than h^2; raise "
        "quadrature_degree to 6 with it (docs/verification.md)",
        choices=(2, 3),
    )
    M_family: str = key(
        "P",
        "element family of M: 'P' (continuous Lagrange) or 'DG' (discontinuous, cell-wise; Lagrangian "
        "frame only: M is advected in the Eulerian one). With 'DG' the M block of the Jacobian is "
        "block-diagonal by cells and solver.linear = 'condensed' or 'condensed_mumps' eliminates M "
        "exactly (docs/performance.md)",
        choices=M_FAMILIES,
    )
    M_degree: int = key(1, "degree of M (P: 1 or 2; DG: 0, 1 or 2)", choices=(0, 1, 2))
    quadrature_degree: int = key(4, "quadrature degree of the forms", check=positive)


@dataclass(frozen=True, kw_only=True)
class SolverConfig(Section):
    """The ``[solver]`` section: run kind, linear solver, Newton options."""

    kind: str = key(
        "fem",
        "'fem': 2D finite elements, one SNES solve per step; 'uniform': the "
        "scene as a spatially uniform field (ODEs in M with the loading's constraints on grad v "
        "and sigma, same model and time scheme), far cheaper than 'fem' ('homogeneous', its earlier "
        "name, is read as 'uniform')",
        choices=SOLVER_KINDS,
        renamed={"homogeneous": "uniform"},
    )
    linear: str = key(
        "auto",
        "fem: linear solver of each Newton iteration: 'mumps' (direct LU), 'fieldsplit' (GMRES "
        "with the M-first block preconditioner: M eliminated by its lumped block, AMG on the "
        "velocity, lumped pressure mass; for meshes and rank counts beyond those measured), 'condensed_mumps' / "
        "'condensed' (discretisation.M_family = 'DG' only: M eliminated exactly cell by cell, the "
        "Stokes-sized (v, p) system solved by MUMPS / by GMRES with the M-first PC's Stokes part) or 'auto' (MUMPS, "
        "faster and leaner than fieldsplit at every size and rank count measured; run.json's "
        "solver_metrics say which and why; docs/performance.md)",
        choices=LINEAR_SOLVERS,
    )
    reuse_jacobian: bool | str = key(
        "auto",
        "fem: keep the factorised Jacobian (MUMPS: modified Newton) or the "
        "AMG set-up (fieldsplit) across iterations and steps while they work (same "
        "tolerances, fewer factorisations for more Newton iterations with MUMPS); 'auto': "
        "with a direct solver from 100 dofs on (below, a factorisation costs little more than a residual "
        "and exact Newton is faster; benchmarks/jacobian_reuse.py, docs/performance.md), with a Krylov "
        "solver always; run.json's solver_metrics say which and why",
        types=(bool, str),
        check=lambda v: None if isinstance(v, bool) or v == "auto" else "expected true, false or 'auto'",
    )
    reuse_rate: float = key(
        0.1,
        "reuse_jacobian with MUMPS: the least residual reduction per iteration that keeps the Jacobian",
        check=unit_interval,
    )
    strengthen_above: int = key(
        0,
        "fieldsplit: after a linear solve of more than this many Krylov iterations, smooth the "
        "velocity AMG's prolongation twice for the rest of the run (fewer Krylov iterations on hard "
        "steps for a set-up that costs several times more, the more so on large meshes; "
        "docs/performance.md); 0: never",
        check=nonneg,
    )
    predictor: bool = key(
        True,
        "fem: start Newton from the extrapolation of the last accepted states, converged to the "
        "same tolerance (relative to the residual at the last state) and retried from the last state "
        "if it fails; fewer Newton iterations with MUMPS (docs/performance.md)",
    )
    predictor_order: int = key(
        2,
        "predictor: the degree of the extrapolation, 2 (the quadratic through the last three states, "
        "taken where its correction to the line is at most a quarter of the line's increment; else, and "
        "until three are known, the line) or 1 (the line through the last two); docs/performance.md",
        choices=(1, 2),
    )
    newton_rtol: float = key(1e-12, "uniform path: Newton tolerance on the scaled residual", check=positive)
    petsc_options: Mapping[str, Any] = key(
        {},
        "PETSc options for the SNES (prefix added by epimech), e.g. "
        "{ snes_rtol = 1e-10 }; they override those `linear` selects",
    )


@dataclass(frozen=True, kw_only=True)
class OutputConfig(Section):
    """The ``[output]`` section: what is written and how often."""

    interval: int = key(10, "write fields.xdmf every `interval` steps (0: initial and final only)", check=nonneg)
    series: bool = key(True, "write series.h5 (area averages each step)")
    checkpoint_interval: int = key(
        100,
        "write a checkpoint (checkpoint/state.h5, for `epimech run "
        "--restart`) every `checkpoint_interval` steps and at the end (0: only at the "
        "end and on SIGTERM/SIGINT)",
        check=nonneg,
    )
    checkpoint_min_seconds: float = key(
        1.0,
        "least wall time (s) between two periodic checkpoints: one due every `checkpoint_interval` "
        "steps is written only if this long has passed since the last (runs of sub-millisecond steps, "
        "such as the uniform path, are not slowed by their checkpoints; a killed run loses at most "
        "this long plus `checkpoint_interval` steps). The step history restarts at every interval "
        "either way, so results do not depend on the timing (0: write at every interval)",
        check=nonneg,
    )


#: (TOML section, Scene attribute, section class), in the order of the docs; [[boundary]] is an array.
SECTIONS: tuple[tuple[str, str, type], ...] = (
    ("scene", "meta", SceneMeta),
    ("geometry", "geometry", GeometryConfig),
    ("model", "model", ModelConfig),
    ("signal", "signal", SignalConfig),
    ("loading", "loading", LoadingConfig),
    ("boundary", "boundaries", BoundaryConfig),
    ("initial", "initial", InitialConfig),
    ("time", "time", TimeConfig),
    ("discretisation", "discretisation", DiscretisationConfig),
    ("solver", "solver", SolverConfig),
    ("output", "output", OutputConfig),
)

#: Sections that are arrays of tables.
ARRAY_SECTIONS = ("boundary",)

#: section -> key -> :class:`Key`, read from the section dataclasses (for --set, sweeps and the docs).
SCHEMA: dict[str, dict[str, Key]] = {section: section_keys(cls) for section, _, cls in SECTIONS}


@dataclass(frozen=True, kw_only=True)
class Scene:
    """A validated scene: one typed section per TOML section, defaults filled in."""

    meta: SceneMeta = field(default_factory=SceneMeta)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    signal: SignalConfig = field(default_factory=SignalConfig)
    loading: LoadingConfig = field(default_factory=LoadingConfig)
    boundaries: tuple[BoundaryConfig, ...] = ()
    initial: InitialConfig = field(default_factory=InitialConfig)
    time: TimeConfig = field(default_factory=TimeConfig)
    discretisation: DiscretisationConfig = field(default_factory=DiscretisationConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    path: Path | None = None
    overrides: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return self.meta.name or (self.path.stem if self.path else "scene")

    def to_dict(self) -> dict[str, Any]:
        """The resolved scene as nested TOML tables (stored in run.json and checkpoints)."""
        out: dict[str, Any] = {}
        for section, attr, _ in SECTIONS:
            value = getattr(self, attr)
            out[section] = (
                [section_to_table(b) for b in value] if section in ARRAY_SECTIONS else section_to_table(value)
            )
        return out


def _check_field(where: str, v: Any, names: frozenset[str]) -> None:
    """A region table must map names to finite numbers (region names are checked against the mesh);
    an expression must parse, use only ``names`` and the expression functions, and its constant
    arithmetic must be finite (:func:`~epimech.scene.expressions.check_expression`)."""
    if isinstance(v, str):
        try:
            check_expression(v, names, where)
        except ExpressionError as e:
            raise SceneError(str(e)) from None
    if isinstance(v, dict):
        if not v:
            raise SceneError(f"'{where}' is an empty region table")
        for r, x in v.items():
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise SceneError(f"'{where}.{r}' = {x!r}: a region table maps region names to numbers")


def _check_finite(where: str, v: Any, names: frozenset[str]) -> None:
    """The numbers of a field value (a number, the values of a region table, a constant expression)
    are finite."""
    values = v.values() if isinstance(v, dict) else [v]
    for x in values:
        if isinstance(x, str):
            x = _constant_value(where, x, names)
        if isinstance(x, (int, float)) and not math.isfinite(float(x)):
            raise SceneError(f"'{where}' = {x!r}: must be a finite number")


def _constant_value(where: str, text: str, names: frozenset[str]) -> float | None:
    """The number an expression without free names (``"2 * pi"``) is; None for a field expression."""
    if names_in(text) & names:
        return None
    try:
        x = float(to_ufl(text, {}, where))
    except ExpressionError as e:
        raise SceneError(str(e)) from None
    except (TypeError, ValueError, ArithmeticError):
        raise SceneError(f"'{where}' = {text!r} does not evaluate to a number") from None
    if not math.isfinite(x):
        raise SceneError(f"'{where}' = {text!r} evaluates to {x}, not a finite number")
    return x


def _check_model(model: Mapping[str, Any], names: frozenset[str]) -> None:
    """Every [model] number (also in region tables and constant expressions) is physical, and
    reciprocal coefficients are equal (once, here)."""
    constants: dict[str, Any] = {}
    for p in PARAMETERS:
        where = f"model.{p.name}"
        v = model[p.name]
        _check_field(where, v, names)
        values = v.values() if isinstance(v, dict) else [v]
        for x in values:
            if isinstance(x, str) and (x := _constant_value(where, x, names)) is None:
                continue  # a field expression: its values exist on the mesh only
            try:
                check_parameter(p.name, x)
            except ParameterError as e:
                raise SceneError(str(e)) from None
        constants[p.name] = _constant_value(where, v, names) if isinstance(v, str) else v
    try:
        check_reciprocity({k: v if v is not None else model[k] for k, v in constants.items()})
    except ParameterError as e:
        raise SceneError(str(e)) from None


def _check_energy(model: Mapping[str, Any]) -> None:
    """A user energy ``module:function`` is imported and probed here, before any mesh is built
    (:func:`epimech.physics.energy.check_energy`); a built-in name needs no probe."""
    if model["energy"] in ENERGIES:
        return
    try:
        check_energy(model["energy"], model["hexagon_factor"], area_term=not model["incompressible"])
    except EnergyError as e:
        raise SceneError(str(e)) from None


def _check_boundary(i: int, b: Mapping[str, Any], constants: frozenset[str]) -> None:
    """Type, value and expressions (of x, y, t and the loading's constants) of a [[boundary]] entry."""
    where = f"boundary[{i}] ('{b['name']}')"
    if b["type"] in ("free", "anchored"):
        if b["value"] is not None:
            raise SceneError(f"{where}: a '{b['type']}' boundary takes no 'value'")
        return
    v = b["value"]
    if v is None or len(v) != 2:
        raise SceneError(f"{where}.value must be a list of 2 components [x, y]")
    for j, comp in enumerate(v):
        ok = isinstance(comp, (int, float, str)) and not isinstance(comp, bool)
        if not ok:
            raise SceneError(f"{where}.value[{j}] = {comp!r}: a number or an expression string")
        if isinstance(comp, float) and not math.isfinite(comp):
            raise SceneError(f"{where}.value[{j}] = {comp!r}: must be a finite number")
        if comp == "free" and b["type"] != "velocity":
            raise SceneError(f"{where}.value[{j}]: 'free' components exist for velocity boundaries only")
        if isinstance(comp, str) and comp != "free":
            _check_field(f"{where}.value[{j}]", comp, frozenset({"x", "y", "t"}) | constants)


#: More fixed steps than this is a typing error (t_end = 1e300, dt = 5e-324), not a run to wait for.
MAX_FIXED_STEPS = 1e9


def _check_lists(data: Mapping[str, Any]) -> None:
    """The lists of [time] and [geometry], and the number of fixed steps."""
    time = data["time"]
    if not time["adaptive"] and time["t_end"] / time["dt"] > MAX_FIXED_STEPS:
        raise SceneError(
            f"'time.t_end' / 'time.dt' = {time['t_end']:g} / {time['dt']:g}: more than {MAX_FIXED_STEPS:.0e} steps"
        )
    for j, t in enumerate(data["time"]["breakpoints"]):
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t < math.inf:
            raise SceneError(f"'time.breakpoints[{j}]' = {t!r}: a finite time > 0")
    for j, r in enumerate(data["geometry"]["refine"]):
        if not isinstance(r, str):
            raise SceneError(f"'geometry.refine[{j}]' = {r!r}: a boundary name")


def _check_cellwise_M(data: Mapping[str, Any]) -> None:
    """A DG M only in the Lagrangian frame (no upwind DG advection of M); P1 or P2 for a continuous
    M; the condensed solvers only with a DG M (its block must be block-diagonal by cells)."""
    d, linear = data["discretisation"], data["solver"]["linear"]
    if d["M_family"] == "P" and d["M_degree"] == 0:
        raise SceneError("discretisation.M_degree = 0 needs M_family = 'DG' (a continuous M has degree 1 or 2)")
    if d["M_family"] == "DG" and d["frame"] != "lagrangian":
        raise SceneError(
            f"discretisation.M_family = 'DG' with frame = {d['frame']!r}: a discontinuous M is "
            "advected in the Eulerian frame, which needs an upwind DG advection (face terms), not "
            "implemented; use M_family = 'P' (SUPG) there or frame = 'lagrangian'"
        )
    if linear in CONDENSED_SOLVERS and d["M_family"] != "DG":
        raise SceneError(
            f"solver.linear = {linear!r} needs discretisation.M_family = 'DG' (M is eliminated cell "
            "by cell; a continuous M couples the cells)"
        )


def validate(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Check a raw scene table against the section dataclasses and fill in defaults."""
    for section in raw:
        if section not in SCHEMA:
            raise SceneError(f"unknown section '[{section}]' (valid: {', '.join(SCHEMA)})")
    data: dict[str, Any] = {}
    for section, keys in SCHEMA.items():
        if section in ARRAY_SECTIONS:
            entries = raw.get(section, [])
            if not isinstance(entries, list):
                raise SceneError(f"'{section}' must be an array of tables ([[{section}]])")
            data[section] = [validate_table(e, keys, f"{section}[{i}]") for i, e in enumerate(entries)]
        else:
            data[section] = validate_table(raw.get(section, {}), keys, section)
    names = frozenset(FIELD_NAMES) | frozenset(loading_constant_names(data["loading"]["type"]))
    _check_model(data["model"], names)
    _check_energy(data["model"])
    _check_field("signal.phi", data["signal"]["phi"], names)
    _check_finite("signal.phi", data["signal"]["phi"], names)
    _check_lists(data)
    data["time"]["breakpoints"] = [float(t) for t in data["time"]["breakpoints"]]
    if data["initial"]["M"] == "file" and not data["initial"]["file"]:
        raise SceneError("initial.M = 'file' needs initial.file (an HDF5 file of shape samples)")
    _check_cellwise_M(data)
    constants = frozenset(loading_constant_names(data["loading"]["type"]))
    for i, b in enumerate(data["boundary"]):
        _check_boundary(i, b, constants)
    return data


def parse_override(text: str) -> tuple[str, str, Any]:
    """'section.key=value' -> (section, key, value); value parsed as TOML, else taken as a string."""
    lhs, sep, rhs = text.partition("=")
    section, dot, name = lhs.strip().partition(".")
    if not sep or not dot or not name:
        raise SceneError(f"--set {text!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs.strip()
    if section not in SCHEMA or section in ARRAY_SECTIONS:
        raise SceneError(f"--set {text!r}: unknown section '{section}'")
    if name not in SCHEMA[section]:
        raise SceneError(f"--set {text!r}: unknown key '{section}.{name}'")
    return section, name, value


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    out = copy.deepcopy(dict(raw))
    for text in overrides:
        section, name, value = parse_override(text)
        out.setdefault(section, {})[name] = value
    return out


def read_toml(p: Path, what: str, error: type[EpimechError]) -> dict[str, Any]:
    """The table of the TOML file ``p``; a missing or invalid file is an ``error`` naming ``what``."""
    if not p.is_file():
        raise error(f"{what} file '{p}' does not exist")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise error(f"{what} file '{p}' is not valid TOML: {e}") from None


def scene_from_data(data: Mapping[str, Any], path: Path | None = None, overrides: Sequence[str] = ()) -> Scene:
    """The typed scene of a validated table (:func:`validate`)."""
    sections: dict[str, Any] = {}
    for section, attr, cls in SECTIONS:
        if section in ARRAY_SECTIONS:
            sections[attr] = tuple(section_from_table(cls, e) for e in data[section])
        else:
            sections[attr] = section_from_table(cls, data[section])
    return Scene(**sections, path=path, overrides=tuple(overrides))


def load_scene(
    path: str | Path | None = None, overrides: Sequence[str] = (), raw: Mapping[str, Any] | None = None
) -> Scene:
    """Read, override and validate a scene (from a TOML file or a ready table ``raw``)."""
    p = Path(path) if path is not None else None
    if raw is None:
        if p is None:
            raise SceneError("no scene given")
        raw = read_toml(p, "scene", SceneError)
    return scene_from_data(validate(apply_overrides(raw, overrides)), p, overrides)


def _doc_row(name: str, spec: Key) -> str:
    default = "required" if spec.default is REQUIRED else repr(spec.default)
    if isinstance(spec.default, float):
        default = f"{spec.default:.6g}"
    doc = spec.doc + (f" (one of {', '.join(map(repr, spec.choices))})" if spec.choices else "")
    return f"| `{name}` | {spec.type_name()} | `{default}` | {doc.replace('|', '/')} |"


def schema_markdown() -> str:
    """The scene reference (docs/scene.md), generated from the section dataclasses."""
    lines = [
        "# Scene reference",
        "",
        "Generated from `epimech/scene/schema.py` by `python -m epimech.scene > docs/scene.md`; "
        "a test keeps it in sync. Any key can be set from the command line with "
        "`--set section.key=value` (value in TOML syntax; bare words are strings).",
        "",
    ]
    for section, keys in SCHEMA.items():
        title = f"[[{section}]] (array of tables)" if section in ARRAY_SECTIONS else f"[{section}]"
        lines += [f"## {title}", "", "| key | type | default | meaning |", "|---|---|---|---|"]
        lines += [_doc_row(name, spec) for name, spec in keys.items()]
        lines.append("")
    return "\n".join(lines)
