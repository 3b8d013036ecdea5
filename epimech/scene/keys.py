"""Scene keys: a dataclass field that carries its TOML type, default, documentation and check.

Each scene section is a frozen, keyword-only dataclass whose fields are declared with :func:`key`;
validation (:func:`section_from_table`), the ``SCHEMA`` table and ``docs/scene.md`` are all read
from those fields, so a key is declared in exactly one place.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from epimech.errors import EpimechError


class SceneError(EpimechError, ValueError):
    """A scene that cannot be run; the message names the offending key."""


class _Required:
    """The default of a key that a table must set."""

    def __repr__(self) -> str:
        return "required"


REQUIRED: Any = _Required()


_TYPE_NAMES = {
    float: "a number",
    int: "an integer",
    str: "a string",
    bool: "true/false",
    list: "a list",
    dict: "a table",
}


log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Key:
    """One scene key: its TOML type(s), default (:data:`REQUIRED`: none), documentation and an optional check."""

    types: tuple[type, ...]
    default: Any
    doc: str
    choices: tuple[Any, ...] | None = None
    check: Callable[[Any], str | None] | None = None  # returns an error text or None
    infinite: bool = False  # inf is a documented value (its meaning is in ``doc``); NaN never is
    renamed: Mapping[Any, Any] | None = None  # an earlier name of a choice -> its name now (read with a warning)

    def validate(self, where: str, value: Any) -> Any:
        """``value`` with ints promoted where a number is expected; a :class:`SceneError` naming ``where``."""
        if float in self.types and isinstance(value, int) and not isinstance(value, bool):
            try:
                value = float(value)
            except OverflowError:
                raise SceneError(f"'{where}' = {value}: too large for a floating-point number") from None
        if isinstance(value, float) and not (math.isfinite(value) or (self.infinite and value == math.inf)):
            allowed = " (inf is allowed)" if self.infinite else ""
            raise SceneError(f"'{where}' = {value!r}: must be a finite number{allowed}")
        if isinstance(value, bool) and bool not in self.types:
            raise SceneError(f"'{where}' must be {self.type_name()}, got {shown(value)}")
        if not isinstance(value, self.types):
            raise SceneError(f"'{where}' must be {self.type_name()}, got {shown(value)}")
        if self.renamed and isinstance(value, str) and value in self.renamed:
            new = self.renamed[value]
            log.warning("'%s' = %r is now called %r; read as %r", where, value, new, new)
            value = new
        if self.choices is not None and value not in self.choices:
            raise SceneError(f"'{where}' = {shown(value)}: expected one of {list(self.choices)}")
        if self.check is not None and (msg := self.check(value)):
            raise SceneError(f"'{where}' = {shown(value)}: {msg}")
        return value

    def type_name(self) -> str:
        return " or ".join(_TYPE_NAMES.get(t, t.__name__) for t in self.types)


def shown(value: Any, limit: int = 80) -> str:
    """``repr(value)`` for a message, shortened if long (a 100 000-character string stays readable)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 20]}... ({len(text)} characters)"


class FrozenTable(Mapping[str, Any]):
    """A read-only TOML table. Unlike ``types.MappingProxyType`` it pickles, so that a scene can be
    read by one MPI rank and sent to the others whole (:func:`epimech.run.collective.on_root`)."""

    __slots__ = ("_items",)

    def __init__(self, items: Mapping[str, Any]) -> None:
        self._items = dict(items)

    def __getitem__(self, k: str) -> Any:
        return self._items[k]

    def __iter__(self) -> Any:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        return repr(self._items)


def frozen_value(v: Any) -> Any:
    """A TOML value as an attribute value: lists become tuples, tables read-only mappings."""
    if isinstance(v, list):
        return tuple(frozen_value(x) for x in v)
    if isinstance(v, Mapping):
        return FrozenTable({k: frozen_value(x) for k, x in v.items()})
    return v


def plain_value(v: Any) -> Any:
    """The inverse of :func:`frozen_value`: tuples become lists, mappings dicts (for JSON and TOML)."""
    if isinstance(v, tuple):
        return [plain_value(x) for x in v]
    if isinstance(v, Mapping):
        return {k: plain_value(x) for k, x in v.items()}
    return v


def key(
    default: Any,
    doc: str,
    *,
    types: tuple[type, ...] | None = None,
    choices: tuple[Any, ...] | None = None,
    check: Callable[[Any], str | None] | None = None,
    infinite: bool = False,
    renamed: Mapping[Any, Any] | None = None,
) -> Any:
    """A dataclass field for one scene key; ``default`` :data:`REQUIRED` makes the key required;
    ``infinite``: inf is a value whose meaning ``doc`` gives (a float is otherwise finite, never NaN)."""
    if types is None:
        types = (type(default),)
    meta = {"key": Key(types, default, doc, choices, check, infinite, renamed)}
    if default is REQUIRED:
        return dataclasses.field(metadata=meta)
    value = frozen_value(default)
    if isinstance(value, FrozenTable):
        return dataclasses.field(default_factory=lambda: frozen_value(default), metadata=meta)
    return dataclasses.field(default=value, metadata=meta)


def section_keys(cls: type) -> dict[str, Key]:
    """The scene keys of a section dataclass, in declaration order."""
    return {f.name: f.metadata["key"] for f in dataclasses.fields(cls) if "key" in f.metadata}


def validate_table(table: Any, keys: Mapping[str, Key], where: str) -> dict[str, Any]:
    """A TOML table checked against ``keys`` (unknown keys, types, choices, checks), defaults filled in."""
    if not isinstance(table, Mapping):
        raise SceneError(f"'[{where}]' must be a table")
    for k in table:
        if k not in keys:
            raise SceneError(f"unknown key '{where}.{k}' (valid keys: {', '.join(sorted(keys))})")
    out: dict[str, Any] = {}
    for k, spec in keys.items():
        if k in table:
            out[k] = spec.validate(f"{where}.{k}", table[k])
        elif spec.default is REQUIRED:
            raise SceneError(f"'{where}' needs a '{k}'")
        else:
            out[k] = copy.deepcopy(spec.default)
    return out


S = TypeVar("S")


def section_from_table(cls: type[S], table: Mapping[str, Any]) -> S:
    """The section dataclass of a validated table (lists as tuples, tables as read-only mappings)."""
    return cls(**{k: frozen_value(v) for k, v in table.items()})


def section_to_table(section: Any) -> dict[str, Any]:
    """The resolved TOML table of a section dataclass (inverse of :func:`section_from_table`)."""
    return {k: plain_value(getattr(section, k)) for k in section_keys(type(section))}


class Section:
    """Base of the section dataclasses."""

    def as_table(self) -> dict[str, Any]:
        """This section as its resolved TOML table (for a consumer that takes a mapping, e.g.
        ``geometry.build_domain`` or ``analysis.stability.analyse``)."""
        return section_to_table(self)


# ---- checks shared by the sections --------------------------------------------------------------
def positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def nonneg(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def finite(v: float) -> str | None:
    return None if math.isfinite(v) else "must be finite"


def gt_one(v: float) -> str | None:
    return None if v > 1 else "must be > 1"


def unit_interval(v: float) -> str | None:
    return None if 0 < v < 1 else "must be in (0, 1)"


def path_name(v: str) -> str | None:
    """A file name the OS can open: no NUL, parts of at most 255 bytes, 4096 in all (Linux's limits)."""
    if "\x00" in v:
        return "a file name cannot contain a NUL character"
    if len(v.encode()) > 4096 or any(len(part.encode()) > 255 for part in v.split("/")):
        return "file name too long (at most 255 bytes per part, 4096 in all)"
    return None


BOUNDARY_TYPES: tuple[str, ...] = ("velocity", "traction", "free", "anchored")


@dataclass(frozen=True, kw_only=True)
class BoundaryConfig(Section):
    """One ``[[boundary]]`` entry (or one that a loading sets): a named facet set and its condition."""

    name: str = key(REQUIRED, "boundary (facet tag) name", types=(str,))
    type: str = key(
        "free",
        "'velocity' (Dirichlet), 'traction' (Neumann, force per current length), "
        "'free' (traction-free) or 'anchored' (v = 0, e.g. attached to the cuticle)",
        choices=BOUNDARY_TYPES,
    )
    value: tuple[float | str, float | str] | None = key(
        None,
        "[x, y] components: numbers or expressions of x, y, t (strings); for a velocity, 'free' "
        "leaves that component unconstrained",
        types=(list,),
    )
