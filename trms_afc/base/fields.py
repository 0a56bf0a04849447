"""
Dataclass fields that carry their own range and meaning: the one source of truth.

A core parameter is declared once, where it belongs, as ``ranged(default, lo, hi, doc)`` (or
``choice(default, options, doc)``). ``check(obj)`` validates a dataclass against those
ranges (its ``validate()`` calls it, then checks what involves several fields), and the ROS
parameter schema, the scenario-file schema, ``config/trms_afc.yaml`` and the README table
are all built from ``spec(cls, name)``.
"""

from dataclasses import dataclass
from dataclasses import field
from dataclasses import fields
import math
from typing import Optional
from typing import Tuple

import numpy as np

META = 'trms_afc'
TYPES = (float, int, bool, str)


@dataclass(frozen=True)
class Range:
    """The allowed values of one field: inclusive [lo, hi] or a set of choices, and meaning."""

    lo: Optional[float] = None
    hi: Optional[float] = None
    choices: Tuple = ()
    doc: str = ''

    def reason(self, name: str, value) -> Optional[str]:
        """Return why ``value`` (or any entry of an array of lanes) is not allowed, or None."""
        if isinstance(value, np.ndarray) and not self.choices:
            for entry in value.ravel():
                why = self.reason(name, float(entry))
                if why:
                    return why
            return None
        if self.choices:
            return None if value in self.choices else \
                f'{name} = {value!r} is not one of {list(self.choices)}'
        if isinstance(value, bool):
            return None
        if isinstance(value, float) and not math.isfinite(value):
            return f'{name} must be finite, got {value}'
        if self.lo is not None and value < self.lo:
            return f'{name} = {value} is below its minimum {self.lo}'
        if self.hi is not None and value > self.hi:
            return f'{name} = {value} is above its maximum {self.hi}'
        return None


def ranged(default, lo: Optional[float] = None, hi: Optional[float] = None, doc: str = ''):
    """Declare a dataclass field with its default, inclusive range and meaning."""
    return field(default=default, metadata={META: Range(lo, hi, (), doc)})


def same_as(cls, name: str):
    """Declare a field with the default, range and meaning of field ``name`` of ``cls``."""
    return field(default=_default(cls, name), metadata={META: spec(cls, name)})


def choice(default, options: Tuple, doc: str = ''):
    """Declare a dataclass field that takes one of ``options``."""
    return field(default=default, metadata={META: Range(choices=tuple(options), doc=doc)})


def spec(cls, name: str) -> Range:
    """Return the ``Range`` of field ``name`` of dataclass ``cls`` (KeyError if it has none)."""
    for f in fields(cls):
        if f.name == name:
            if META not in f.metadata:
                raise KeyError(f'{cls.__name__}.{name} declares no range')
            return f.metadata[META]
    raise KeyError(f'{cls.__name__} has no field {name!r}')


def ranged_names(cls) -> Tuple[str, ...]:
    """Return the names of the fields of ``cls`` that declare a range, in order."""
    return tuple(f.name for f in fields(cls) if META in f.metadata)


def check(obj, label: str = '') -> None:
    """Raise ValueError naming the first field of ``obj`` outside its declared range."""
    prefix = f'{label}.' if label else ''
    for f in fields(obj):
        r = f.metadata.get(META)
        if r is not None:
            reason = r.reason(prefix + f.name, getattr(obj, f.name))
            if reason:
                raise ValueError(reason)


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name, type, default, inclusive range or choices, meaning."""

    name: str
    type: type
    default: object
    min: Optional[float] = None
    max: Optional[float] = None
    choices: Tuple = ()
    description: str = ''
    read_only: bool = False

    def __post_init__(self):
        """Refuse a spec whose own default it would reject (a broken schema fails early)."""
        if self.type not in TYPES:
            raise TypeError(f'parameter {self.name}: type must be one of {TYPES}')
        reason = validate(self, self.default)
        if reason:
            raise ValueError(f'schema default rejected: {reason} (fix its declaration)')

    @property
    def range_text(self) -> str:
        """Describe the allowed values, for humans."""
        if self.choices:
            return ' / '.join(str(c) for c in self.choices)
        if self.min is not None or self.max is not None:
            return f'[{_number(self.min)}, {_number(self.max)}]'
        return ''


def _number(value) -> str:
    if isinstance(value, int):
        return str(value)
    return f'{value:g}'


def validate(spec: ParamSpec, value) -> Optional[str]:
    """
    Return why ``value`` is not acceptable for ``spec``, or None if it is.

    Types are strict, as in ROS: a float parameter takes a float (not an int), an int
    parameter an int (not a bool).
    """
    if spec.type is bool:
        ok = isinstance(value, bool)
    elif spec.type is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif spec.type is float:
        ok = isinstance(value, float)
    else:
        ok = isinstance(value, str)
    if not ok:
        return (f'{spec.name} must be of type {spec.type.__name__}, got '
                f'{type(value).__name__} {value!r}')
    if spec.type is float and not math.isfinite(value):
        return f'{spec.name} must be finite, got {value}'
    if spec.min is not None and value < spec.min:
        return f'{spec.name} = {value} is below its minimum {spec.min}'
    if spec.max is not None and value > spec.max:
        return f'{spec.name} = {value} is above its maximum {spec.max}'
    if spec.choices and value not in spec.choices:
        return f'{spec.name} = {value!r} is not one of {list(spec.choices)}'
    return None


def coerce(spec: ParamSpec, value):
    """
    Return ``value`` as the type its writer meant, where that is unambiguous.

    An int for a float parameter is that float (``-p rate_hz:=1000``, the most common
    slip), a whole float for an int parameter that int; anything else is left for
    ``validate`` to judge.
    """
    if spec.type is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if spec.type is int and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def expected(spec: ParamSpec) -> str:
    """Describe what ``spec`` accepts, e.g. 'a float in [1, 2000]'."""
    kind = {bool: 'a bool', int: 'an int', float: 'a float', str: 'a string'}[spec.type]
    if spec.choices:
        return f'{kind}, one of {", ".join(str(c) for c in spec.choices)}'
    return f'{kind} in {spec.range_text}' if spec.range_text else kind


def field_specs(cls, prefix: str, names=None, read_only: bool = False,
                defaults=None) -> Tuple[ParamSpec, ...]:
    """
    One ``ParamSpec`` per ranged field of dataclass ``cls`` (or the fields ``names``).

    Named ``prefix.field``; the default is the field's (or ``getattr(defaults, field)``).
    """
    specs = []
    for name in names if names is not None else ranged_names(cls):
        r = spec(cls, name)
        default = getattr(defaults, name) if defaults is not None else _default(cls, name)
        specs.append(ParamSpec(f'{prefix}.{name}' if prefix else name, type(default), default,
                               r.lo, r.hi, r.choices, r.doc, read_only))
    return tuple(specs)


def _default(cls, name: str):
    for f in fields(cls):
        if f.name == name:
            return f.default
    raise KeyError(name)
