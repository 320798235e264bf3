"""The range of every numeric parameter, declared next to its default.

A parameters dataclass states each numeric field's range where it states its default::

    @dataclass(frozen=True)
    class SimParams(RangeChecked):
        dt: float = positive(0.05)
        noise_std: float = non_negative(0.0, "0: no noise")
        default_max_steps: int = at_least(1, 6000)

The range lives in the field's metadata (:data:`RANGE`). :class:`RangeChecked` checks every
declared range when an instance is made (a value outside raises
:class:`~herdflow.errors.InvalidValue` naming the field), and
:func:`herdflow.loader.dataclass_from_section` checks them while reading params.yaml, so a
bad value always reads the same way::

    error: params.yaml: sim.dt: must be > 0, got -0.05

A range applies to a number, to every number of a list, tuple or mapping of numbers (the
message names the item: ``env.n_sheep[0]``), or, given as a tuple of ranges, one range per
position of a fixed-length tuple. ``None`` passes where the field's type allows it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any, Union, get_args, get_origin, get_type_hints

from herdflow.errors import InvalidValue

# The metadata key of a field's declared range.
RANGE = "herdflow.range"
# The default of a field that has none (the caller gives every value): ``non_negative(REQUIRED)``.
REQUIRED: Any = dataclasses.MISSING


@dataclass(frozen=True)
class Range:
    """An interval a numeric parameter must lie in.

    :param low: the least value (``-inf``: none)
    :param high: the largest value (``inf``: none)
    :param low_open: ``low`` itself is outside
    :param high_open: ``high`` itself is outside
    :param note: what a boundary value means, shown with the range (e.g. ``"0: off"``)
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    note: str = ""

    def __contains__(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return bool(above and below)

    @property
    def bounded(self) -> bool:
        """Whether some finite number lies outside the range."""
        return math.isfinite(self.low) or math.isfinite(self.high)

    def describe(self) -> str:
        """The range in words: ``> 0``, ``>= 1``, ``in [0, 1)``, ``any number``."""
        low, high = math.isfinite(self.low), math.isfinite(self.high)
        if low and high:
            text = f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        elif low:
            text = f"{'>' if self.low_open else '>='} {self.low:g}"
        elif high:
            text = f"{'<' if self.high_open else '<='} {self.high:g}"
        else:
            text = "any number"
        return f"{text} ({self.note})" if self.note else text

    def problem(self, value: Any) -> str | None:
        """What is wrong with one value (None: nothing)."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return f"expected a number, got {value!r}"
        if not math.isfinite(value):
            return f"must be finite, got {value!r}"
        if value not in self:
            return f"must be {self.describe()}, got {value!r}"
        return None


def _field(default: Any, declared: Range | tuple[Range, ...]) -> Any:
    if default is REQUIRED:
        return dataclasses.field(metadata={RANGE: declared})
    return dataclasses.field(default=default, metadata={RANGE: declared})


def positive(default: Any, note: str = "") -> Any:
    """A field whose numbers are > 0 (durations, masses, sizes, scales).

    :param default: the field's default
    :param note: what the range means, for the message
    """
    return _field(default, Range(0, low_open=True, note=note))


def non_negative(default: Any, note: str = "") -> Any:
    """A field whose numbers are >= 0 (say in ``note`` what 0 means, e.g. ``"0: off"``).

    :param default: the field's default
    :param note: what the range means, for the message
    """
    return _field(default, Range(0, note=note))


def non_positive(default: Any, note: str = "") -> Any:
    """A field whose numbers are <= 0 (penalties: rewards that only take away).

    :param default: the field's default
    :param note: what the range means, for the message
    """
    return _field(default, Range(high=0, note=note))


def at_least(minimum: float, default: Any, note: str = "") -> Any:
    """A field whose numbers are >= ``minimum`` (counts, step limits: ``at_least(1, ...)``).

    :param minimum: the least value
    :param default: the field's default
    :param note: what the range means, for the message
    """
    return _field(default, Range(minimum, note=note))


def between(
    low: float, high: float, default: Any, *, low_open: bool = False, high_open: bool = False, note: str = ""
) -> Any:
    """A field whose numbers lie in [low, high] (either end open on request).

    :param low: the least value
    :param high: the largest value
    :param default: the field's default
    :param low_open: ``low`` itself is outside
    :param high_open: ``high`` itself is outside
    :param note: what the range means, for the message
    """
    return _field(default, Range(low, high, low_open, high_open, note))


def fraction(default: Any, note: str = "") -> Any:
    """A field whose numbers are probabilities or fractions, in [0, 1].

    :param default: the field's default
    :param note: what the range means, for the message
    """
    return _field(default, Range(0, 1, note=note))


def any_number(default: Any, note: str = "") -> Any:
    """A numeric field that takes any finite number (declared, so that no field is left out).

    :param default: the field's default
    :param note: why it has no bounds, for the reader
    """
    return _field(default, Range(note=note))


def per_position(default: Any, *ranges: Range) -> Any:
    """A fixed-length tuple field with one range per position (e.g. ``(start, stop, step)``).

    :param default: the field's default
    :param ranges: the range of each position
    """
    return _field(default, tuple(ranges))


def declared_range(cls: type, name: str) -> Range | tuple[Range, ...] | None:
    """The range field ``name`` of dataclass ``cls`` declares (None: none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get(RANGE)
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def _items(value: Any, declared: Range | tuple[Range, ...], key: str) -> Iterator[tuple[str, Any, Range | None]]:
    """(key, number, range) for every number of ``value``, with the item's index in the key
    (range None: ``value`` has not the length of a per-position range)."""
    if isinstance(declared, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(declared):
            yield key, value, None
            return
        for k, (item, item_range) in enumerate(zip(value, declared)):
            yield f"{key}[{k}]", item, item_range
    elif isinstance(value, (list, tuple)):
        for k, item in enumerate(value):
            yield from _items(item, declared, f"{key}[{k}]")
    elif isinstance(value, Mapping):
        for name, item in value.items():
            yield from _items(item, declared, f"{key}.{name}")
    else:
        yield key, value, declared


def range_problem(value: Any, declared: Range | tuple[Range, ...], key: str) -> tuple[str, str] | None:
    """The first value of ``value`` outside ``declared``: (its key, what is wrong), or None.

    :param value: a number, or a list, tuple or mapping of them
    :param declared: a range, or one range per position of a fixed-length tuple
    :param key: the name of ``value``, the start of the key reported
    """
    for item_key, item, item_range in _items(value, declared, key):
        if item_range is None:
            return item_key, f"expected a list of {len(declared)} numbers, got {item!r}"
        message = item_range.problem(item)
        if message is not None:
            return item_key, message
    return None


def _allows_none(hint: Any) -> bool:
    return get_origin(hint) in (Union, types.UnionType) and type(None) in get_args(hint)


@cache
def _ranged_fields(cls: type) -> tuple[tuple[str, Range | tuple[Range, ...], bool], ...]:
    hints = get_type_hints(cls)
    return tuple(
        (f.name, f.metadata[RANGE], _allows_none(hints[f.name])) for f in dataclasses.fields(cls) if RANGE in f.metadata
    )


def check_ranges(instance: Any) -> None:
    """Every declared range of a dataclass instance.

    :raises InvalidValue: naming the first field (or item) outside its range
    """
    for name, declared, allows_none in _ranged_fields(type(instance)):
        value = getattr(instance, name)
        if value is None and allows_none:
            continue
        problem = range_problem(value, declared, name)
        if problem is not None:
            raise InvalidValue(*problem)


class RangeChecked:
    """Base of a parameters dataclass whose fields declare ranges: making an instance
    checks them. A subclass with its own ``__post_init__`` calls ``super().__post_init__()``
    first, so the ranges are checked before the checks that relate fields to each other."""

    def __post_init__(self) -> None:
        check_ranges(self)
