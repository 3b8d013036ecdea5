"""Scenes: a TOML file (+ the geometry it names) that selects what a run contains.

Every valid key is declared in :data:`SCHEMA` (section -> key -> :class:`Key`); ``docs/scene.md``
is generated from it (``python -m epimech.scene.schema``) and a test keeps the two in sync. Loading a
scene validates it completely: an unknown section or key, a value of the wrong type, or a
non-physical parameter is a :class:`SceneError` that names ``section.key``.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from epimech.errors import EpimechError
from epimech.scene.expressions import FIELD_NAMES, ExpressionError, check_expression
from epimech.physics.parameters import PARAMETERS, ParameterError, check_parameter


class SceneError(EpimechError, ValueError):
    """A scene that cannot be run; the message names the offending key."""


@dataclass(frozen=True)
class Key:
    """One scene key: its type(s), default, documentation and an optional check."""

    types: tuple[type, ...]
    default: Any
    doc: str
    choices: tuple[Any, ...] | None = None
    check: Callable[[Any], str | None] | None = None  # returns an error text or None

    def validate(self, where: str, value: Any) -> Any:
        if float in self.types and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, bool) and bool not in self.types:
            raise SceneError(f"'{where}' must be {self.type_name()}, got {value!r}")
        if not isinstance(value, self.types):
            raise SceneError(f"'{where}' must be {self.type_name()}, got {value!r}")
        if self.choices is not None and value not in self.choices:
            raise SceneError(f"'{where}' = {value!r}: expected one of {list(self.choices)}")
        if self.check is not None and (msg := self.check(value)):
            raise SceneError(f"'{where}' = {value!r}: {msg}")
        return value

    def type_name(self) -> str:
        names = {float: "a number", int: "an integer", str: "a string", bool: "true/false",
                 list: "a list", dict: "a table"}
        return " or ".join(names.get(t, t.__name__) for t in self.types)


def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _nonneg(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def _finite(v: float) -> str | None:
    return None if math.isfinite(v) else "must be finite"


def _gt_one(v: float) -> str | None:
    return None if v > 1 else "must be > 1"


GEOMETRY_SHAPES = ("rectangle", "channel", "ellipse", "disk", "wing", "file")

#: What a spatially varying scene value may be (docs/geometry.md): a number, an expression of
#: x, y (evaluation configuration), X, Y (initial positions) and t, or a table region -> number.
FIELD_DOC = ("; a number, an expression of x, y, X, Y, t, or a table {region = number} (unlisted regions "
             "take the default)")


def _model_keys() -> dict[str, Key]:
    keys = {p.name: Key((float,) if p.name == "M0" else (float, str, dict), p.default,
                        p.doc + ("" if p.name == "M0" else FIELD_DOC)) for p in PARAMETERS}
    keys["energy"] = Key((str,), "isotropic", "energy density F(M): 'isotropic' (Eq. 7), 'euler2' "
                         "(2nd-order Euler perimeter), 'exact' (exact ellipse perimeter) or 'module:function'")
    keys["hexagon_factor"] = Key((bool,), False, "multiply the euler2 perimeter by c_h = (2 sqrt 3 / pi)^(1/2)")
    keys["incompressible"] = Key((bool,), True, "div v = 0 enforced by a pressure p (SI, 'Incompressible "
                                 "case'); false: compressible, area elasticity K, no p")
    keys["formulation"] = Key((str,), "direct", "shape unknown: 'direct' (M itself, Eq. 2) or 'log' "
                              "(log-conformation psi = log M, M = exp(psi): SPD by construction); see "
                              "docs/robustness.md", choices=("direct", "log"))
    return keys


BOUNDARY_TYPES = ("velocity", "traction", "free", "anchored")

#: Constants a loading provides to the scene's expressions (epimech.scene.loadings).
LOADING_CONSTANTS: dict[str, tuple[str, ...]] = {"none": (), "stretch": ("lam",)}

SCHEMA: dict[str, dict[str, Key]] = {
    "scene": {
        "name": Key((str,), "", "a label stored in run.json"),
        "description": Key((str,), "", "free text stored in run.json"),
    },
    "geometry": {
        "shape": Key((str,), "rectangle", "domain: 'rectangle' (boundaries left, right, bottom, top; region "
                     "tissue), 'channel' (the same, gmsh-meshed: walls bottom/top, ends left/right), 'ellipse' "
                     "(axes length x height, centred at 0; boundary 'boundary'), 'disk' (radius), 'wing' (regions "
                     "hinge, blade; boundaries hinge_end, distal, anterior, posterior) or 'file' (a gmsh .msh "
                     "with named physical groups); see docs/geometry.md", choices=GEOMETRY_SHAPES),
        "mesher": Key((str,), "auto", "'structured' (builtin crossed/left/right triangles, rectangle only), "
                      "'gmsh' (unstructured); 'auto': structured for the rectangle, gmsh otherwise",
                      choices=("auto", "structured", "gmsh")),
        "length": Key((float,), 1.0, "size along x (L0): rectangle/channel length, ellipse x-axis, wing blade "
                      "length (hinge junction to distal tip)", check=_positive),
        "height": Key((float,), 1.0, "size along y: rectangle/channel height, ellipse y-axis, wing blade width",
                      check=_positive),
        "nx": Key((int,), 16, "cells along x (structured rectangle)", check=_positive),
        "ny": Key((int,), 16, "cells along y (structured rectangle)", check=_positive),
        "diagonal": Key((str,), "crossed", "triangulation of the structured rectangle's squares",
                        choices=("left", "right", "crossed")),
        "radius": Key((float,), 0.5, "disk radius", check=_positive),
        "hinge_length": Key((float,), 0.25, "wing: length of the hinge region (proximal to x = 0)", check=_positive),
        "hinge_width": Key((float,), 0.3, "wing: width of the hinge (< height)", check=_positive),
        "tip_length": Key((float,), 0.3, "wing: length of the rounded distal tip (< length); its arc is the "
                          "'distal' boundary", check=_positive),
        "mesh_size": Key((float,), 0.0, "gmsh target element size (0: max(length, height)/20, disk: radius/10)",
                         check=_nonneg),
        "refine": Key((list,), [], "gmsh: names of boundaries near which elements have size refine_size"),
        "refine_size": Key((float,), 0.0, "element size at the refined boundaries (0: mesh_size/4)", check=_nonneg),
        "refine_distance": Key((float,), 0.0, "distance from the refined boundaries within which refine_size "
                               "holds (growing back to mesh_size over the same distance; 0: 4 refine_size)",
                               check=_nonneg),
        "file": Key((str,), "", "shape = 'file': path of a gmsh .msh file (relative to the scene file) whose "
                    "physical groups name the regions (surfaces) and boundaries (curves)"),
    },
    "model": _model_keys(),
    "signal": {
        "phi": Key((float, str, dict), math.pi / 2, "direction angle of the signal n = (cos phi, sin phi) that "
                   "orients zetaQ, betaQ (Eq. 24)" + FIELD_DOC),
    },
    "loading": {
        "type": Key((str,), "none", "'stretch': uniaxial stretch along x at rate `rate` until the length is "
                    "`ratio` L0, then held (paper Fig. 3); 'contraction_elongation': traction-free tissue, active "
                    "terms drive it (Fig. 4; rigid-body modes pinned); 'shear': plane Couette flow, traction "
                    "(+-sigma_b, 0) on top/bottom, periodic in x (Fig. 5); 'none': only the [[boundary]] list",
                    choices=("none", "stretch", "contraction_elongation", "shear")),
        "rate": Key((float,), 1.0, "stretch rate lambda = d_x v_x while stretching", check=_positive),
        "ratio": Key((float,), 5.0, "final length / initial length, a", check=_gt_one),
        "sigma_b": Key((float,), 0.0, "shear loading: boundary shear stress sigma_b (sigma_xy on y = top, "
                       "opposite on the bottom)", check=_finite),
    },
    "boundary": {  # each entry of the [[boundary]] array of tables
        "name": Key((str,), None, "boundary (facet tag) name"),
        "type": Key((str,), "free", "'velocity' (Dirichlet), 'traction' (Neumann, force per current length), "
                    "'free' (traction-free) or 'anchored' (v = 0, e.g. attached to the cuticle)",
                    choices=BOUNDARY_TYPES),
        "value": Key((list,), None, "[x, y] components: numbers or expressions of x, y, t (strings); for a "
                     "velocity, 'free' leaves that component unconstrained"),
    },
    "initial": {
        "M": Key((str,), "isotropic", "initial shape tensor: 'isotropic' (M = model.M0 I) or 'file' (point "
                 "samples in initial.file, interpolated linearly; format in docs/geometry.md)",
                 choices=("isotropic", "file")),
        "file": Key((str,), "", "initial.M = 'file': HDF5 file with datasets points (n, 2) and M (n, 3) = "
                    "(Mxx, Mxy, Myy), or an XDMF file with a nodal field M (last time), relative to the "
                    "scene file"),
    },
    "time": {
        "t_end": Key((float,), 1.0, "end time (units of the scene, tau_r = 1 in the demos)", check=_positive),
        "dt": Key((float,), 0.01, "time step (the initial one where it adapts)", check=_positive),
        "scheme": Key((str,), "midpoint", "'midpoint' (implicit midpoint: 2nd order, keeps det M in "
                      "incompressible flow), 'bdf2' (variable-step BDF2, first step BE) or 'backward_euler'",
                      choices=("midpoint", "bdf2", "backward_euler")),
        "breakpoints": Key((list,), [], "times that steps end on exactly (e.g. where an expression of t "
                           "switches)"),
        "max_cutbacks": Key((int,), 6, "how many times a step whose Newton solve fails is retried with dt/2",
                            check=_nonneg),
        "adaptive": Key((bool,), False, "adapt dt to a local error estimate (Milne's device: the step against a "
                        "polynomial extrapolation of the last states; docs/verification.md); dt is the first step"),
        "tolerance": Key((float,), 1e-4, "adaptive: local error per step allowed, relative to the largest nodal "
                         "value of M and of the node positions", check=_positive),
        "dt_min": Key((float,), 1e-8, "adaptive: smallest step before the run stops", check=_positive),
        "dt_max": Key((float,), math.inf, "adaptive: largest step", check=_positive),
        "growth": Key((float,), 2.0, "adaptive: largest factor between successive steps", check=_gt_one),
        "steady_tol": Key((float,), 0.0, "stop before t_end once max |M(t+dt) - M(t)| / (dt |M|) < steady_tol "
                          "(a steady state; 0: always run to t_end)", check=_nonneg),
    },
    "discretisation": {
        "frame": Key((str,), "lagrangian", "'lagrangian': the mesh moves with v (no advection term); "
                     "'eulerian': fixed mesh, M advected with SUPG stabilisation and a weak upwind inflow "
                     "condition", choices=("lagrangian", "eulerian")),
        "inflow_M": Key((str,), "homogeneous", "Eulerian frame: M carried in where v.n < 0: 'homogeneous' (the "
                        "state of the same loading solved as a uniform field, step by step) or 'initial' (M0 I)",
                        choices=("homogeneous", "initial")),
        "supg": Key((float,), 1.0, "Eulerian frame: SUPG parameter scale (tau = supg / sqrt((2/dt)^2 + "
                    "(2|v|/h)^2)); 0 switches stabilisation off", check=_nonneg),
        "v_degree": Key((int,), 2, "Lagrange degree of v; p has one degree less (Taylor-Hood P2-P1 or P3-P2). "
                        "P3 makes grad v third-order accurate, so that M in P2 converges faster than h^2; raise "
                        "quadrature_degree to 6 with it (docs/verification.md)",
                        choices=(2, 3)),
        "M_degree": Key((int,), 1, "Lagrange degree of M", choices=(1, 2)),
        "quadrature_degree": Key((int,), 4, "quadrature degree of the forms", check=_positive),
    },
    "solver": {
        "kind": Key((str,), "fem", "'fem': 2D finite elements, one SNES solve per step; 'homogeneous': the "
                    "scene as a spatially uniform field (ODEs in M with the loading's constraints on grad v "
                    "and sigma, same model and time scheme), milliseconds per run", choices=("fem", "homogeneous")),
        "linear": Key((str,), "mumps", "fem: linear solver of each Newton iteration: 'mumps' (direct LU, the "
                      "default for small runs) or 'fieldsplit' (GMRES with a Schur-complement fieldsplit: AMG on "
                      "v, pressure mass and the M block on the complement; for large meshes, docs/performance.md)",
                      choices=("mumps", "fieldsplit")),
        "reuse_jacobian": Key((bool,), True, "fem: keep the factorised Jacobian (MUMPS: modified Newton) or the "
                              "AMG set-up (fieldsplit) across iterations and steps while they work (same "
                              "tolerances, ~3x fewer factorisations; docs/performance.md)"),
        "reuse_rate": Key((float,), 0.1, "reuse_jacobian with MUMPS: the least residual reduction per iteration "
                          "that keeps the Jacobian", check=lambda v: None if 0 < v < 1 else "must be in (0, 1)"),
        "newton_rtol": Key((float,), 1e-12, "homogeneous path: Newton tolerance on the scaled residual",
                           check=_positive),
        "petsc_options": Key((dict,), {}, "PETSc options for the SNES (prefix added by epimech), e.g. "
                             "{ snes_rtol = 1e-10 }; they override those `linear` selects"),
    },
    "output": {
        "interval": Key((int,), 10, "write fields.xdmf every `interval` steps (0: initial and final only)",
                        check=_nonneg),
        "series": Key((bool,), True, "write series.h5 (area averages each step)"),
        "checkpoint_interval": Key((int,), 100, "write a checkpoint (checkpoint/state.h5, for `epimech run "
                                   "--restart`) every `checkpoint_interval` steps and at the end (0: only at the "
                                   "end and on SIGTERM/SIGINT)", check=_nonneg),
    },
}

#: Sections that are arrays of tables.
ARRAY_SECTIONS = ("boundary",)


@dataclass
class Scene:
    """A validated scene: ``data[section][key]``, with defaults filled in."""

    data: dict[str, Any]
    path: Path | None = None
    overrides: list[str] = field(default_factory=list)

    def __getitem__(self, section: str) -> Any:
        return self.data[section]

    @property
    def name(self) -> str:
        return self.data["scene"]["name"] or (self.path.stem if self.path else "scene")

    def model_values(self) -> dict[str, Any]:
        """The [model] coefficients (numbers, expressions or region tables), without the flags."""
        return {p.name: self.data["model"][p.name] for p in PARAMETERS}

    def to_dict(self) -> dict[str, Any]:
        return copy.deepcopy(self.data)


def _validate_table(section: str, table: Mapping[str, Any], keys: Mapping[str, Key],
                    where: str | None = None) -> dict[str, Any]:
    where = where or section
    if not isinstance(table, Mapping):
        raise SceneError(f"'[{where}]' must be a table")
    for k in table:
        if k not in keys:
            raise SceneError(f"unknown key '{where}.{k}' (valid keys: {', '.join(sorted(keys))})")
    out: dict[str, Any] = {}
    for k, key in keys.items():
        if k in table:
            out[k] = key.validate(f"{where}.{k}", table[k])
        elif key.default is None:
            if section in ARRAY_SECTIONS and k in ("name",):
                raise SceneError(f"'{where}' needs a '{k}'")
            out[k] = None
        else:
            out[k] = copy.deepcopy(key.default)
    return out


def _check_field(where: str, v: Any, names: frozenset[str] = frozenset(FIELD_NAMES)) -> None:
    """A region table must map names to numbers (region names are checked against the mesh); an
    expression must parse and use only ``names`` and the expression functions."""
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


def _check_model(model: dict[str, Any], names: frozenset[str]) -> None:
    for p in PARAMETERS:
        v = model[p.name]
        _check_field(f"model.{p.name}", v, names)
        values = v.values() if isinstance(v, dict) else [v]
        for x in values:
            if isinstance(x, str):
                continue  # an expression: checked when evaluated on the mesh
            try:
                check_parameter(p.name, x)
            except ParameterError as e:
                raise SceneError(str(e)) from None


def _check_boundary(i: int, b: dict[str, Any]) -> None:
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
        if comp == "free" and b["type"] != "velocity":
            raise SceneError(f"{where}.value[{j}]: 'free' components exist for velocity boundaries only")


def validate(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Check a raw scene table against :data:`SCHEMA` and fill in defaults."""
    for section in raw:
        if section not in SCHEMA:
            raise SceneError(f"unknown section '[{section}]' (valid: {', '.join(SCHEMA)})")
    data: dict[str, Any] = {}
    for section, keys in SCHEMA.items():
        if section in ARRAY_SECTIONS:
            entries = raw.get(section, [])
            if not isinstance(entries, list):
                raise SceneError(f"'{section}' must be an array of tables ([[{section}]])")
            data[section] = [_validate_table(section, e, keys, f"{section}[{i}]") for i, e in enumerate(entries)]
        else:
            data[section] = _validate_table(section, raw.get(section, {}), keys)
    names = frozenset(FIELD_NAMES) | set(LOADING_CONSTANTS.get(data["loading"]["type"], ()))
    _check_model(data["model"], names)
    _check_field("signal.phi", data["signal"]["phi"], names)
    for j, t in enumerate(data["time"]["breakpoints"]):
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not t > 0:
            raise SceneError(f"'time.breakpoints[{j}]' = {t!r}: a time > 0")
    for j, r in enumerate(data["geometry"]["refine"]):
        if not isinstance(r, str):
            raise SceneError(f"'geometry.refine[{j}]' = {r!r}: a boundary name")
    if data["initial"]["M"] == "file" and not data["initial"]["file"]:
        raise SceneError("initial.M = 'file' needs initial.file (an HDF5 file of shape samples)")
    for i, b in enumerate(data["boundary"]):
        _check_boundary(i, b)
    return data


def parse_override(text: str) -> tuple[str, str, Any]:
    """'section.key=value' -> (section, key, value); value parsed as TOML, else taken as a string."""
    lhs, sep, rhs = text.partition("=")
    section, dot, key = lhs.strip().partition(".")
    if not sep or not dot or not key:
        raise SceneError(f"--set {text!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs.strip()
    if section not in SCHEMA or section in ARRAY_SECTIONS:
        raise SceneError(f"--set {text!r}: unknown section '{section}'")
    if key not in SCHEMA[section]:
        raise SceneError(f"--set {text!r}: unknown key '{section}.{key}'")
    return section, key, value


def apply_overrides(raw: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    raw = copy.deepcopy(raw)
    for text in overrides:
        section, key, value = parse_override(text)
        raw.setdefault(section, {})[key] = value
    return raw


def read_toml(p: Path, what: str, error: type[EpimechError]) -> dict[str, Any]:
    """The table of the TOML file ``p``; a missing or invalid file is an ``error`` naming ``what``."""
    if not p.is_file():
        raise error(f"{what} file '{p}' does not exist")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise error(f"{what} file '{p}' is not valid TOML: {e}") from None


def load_scene(path: str | Path | None = None, overrides: Sequence[str] = (),
               raw: Mapping[str, Any] | None = None) -> Scene:
    """Read, override and validate a scene (from a TOML file or a ready table ``raw``)."""
    p = Path(path) if path is not None else None
    if raw is None:
        if p is None:
            raise SceneError("no scene given")
        raw = read_toml(p, "scene", SceneError)
    data = validate(apply_overrides(dict(raw), overrides))
    return Scene(data, p, list(overrides))


def schema_markdown() -> str:
    """The scene reference (docs/scene.md), generated from :data:`SCHEMA`."""
    lines = ["# Scene reference", "",
             "Generated from `epimech/scene/schema.py` by `python -m epimech.scene.schema > docs/scene.md`; "
             "a test keeps it in sync. Any key can be set from the command line with "
             "`--set section.key=value` (value in TOML syntax; bare words are strings).", ""]
    for section, keys in SCHEMA.items():
        title = f"[[{section}]] (array of tables)" if section in ARRAY_SECTIONS else f"[{section}]"
        lines += [f"## {title}", "", "| key | type | default | meaning |", "|---|---|---|---|"]
        for k, key in keys.items():
            default = "required" if key.default is None and k == "name" else repr(key.default)
            if isinstance(key.default, float):
                default = f"{key.default:.6g}"
            doc = key.doc + (f" (one of {', '.join(map(repr, key.choices))})" if key.choices else "")
            lines.append(f"| `{k}` | {key.type_name()} | `{default}` | {doc.replace('|', '/')} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(schema_markdown())
