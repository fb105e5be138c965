"""One way to check a configuration table (a scenario, an airframe, a session plan, a stick
calibration): every key known, of the right type, within its range; the error names the file,
the key and the reason, and nothing half-built is returned.

A spec maps each key to ``(types, check, default)``: ``types`` a type or tuple (``NUM`` for a
number; a bool is never taken as a number), ``check(value) -> reason or None``, and ``default``
(``REQUIRED``: the key must be given).

>>> take({"dt": 0.01}, {"dt": (NUM, positive, REQUIRED), "engine": (str, None, "native")}, "run", "x.toml")
{'dt': 0.01, 'engine': 'native'}
>>> take({"dt": -1}, {"dt": (NUM, positive, REQUIRED)}, "run", "x.toml")
Traceback (most recent call last):
...
hoid_fsim.validate.ConfigError: x.toml: run.dt = -1.0 must be > 0
"""

from __future__ import annotations

import math

REQUIRED = object()
NUM = (int, float)


class ConfigError(ValueError):
    """A configuration file or table is invalid (the message names the file and the key)."""


def positive(v):
    return None if v > 0 else "must be > 0"


def nonneg(v):
    return None if v >= 0 else "must be >= 0"


def finite(v):
    return None if math.isfinite(v) else "must be finite"


def one_of(*names):
    def check(v):
        return None if v in names else f"must be one of {', '.join(map(repr, names))}"

    return check


def in_range(lo, hi, lo_open=False, hi_open=False):
    """``lo <= v <= hi`` (``<`` on an open end)."""

    def check(v):
        ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
        return None if ok else (f"must be in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}")

    return check


def all_of(*checks):
    def check(v):
        for c in checks:
            r = c(v)
            if r:
                return r
        return None

    return check


def take(table, spec: dict, where: str, file: str, error: type[ValueError] = ConfigError) -> dict:
    """The checked values of ``table`` (defaults filled in, numbers as float); raises ``error``
    naming ``file`` and ``where.key`` for an unknown key, a missing required one, a wrong type or
    a value its check rejects."""
    if not isinstance(table, dict):
        raise error(f"{file}: [{where}] must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(spec))
    if unknown:
        raise error(
            f"{file}: unknown key {where + '.' if where else ''}{unknown[0]!s} "
            f"(allowed: {', '.join(sorted(spec))})"
        )
    out = {}
    for key, (types, check, default) in spec.items():
        name = f"{where}.{key}" if where else key
        if key not in table:
            if default is REQUIRED:
                raise error(f"{file}: missing required key {name}")
            out[key] = default
            continue
        v = table[key]
        # bool is an int subclass: do not let `true` pass as a number
        if (isinstance(v, bool) and types is not bool and bool not in _tuple(types)) or not isinstance(
            v, types
        ):
            want = (
                types.__name__
                if isinstance(types, type)
                else ("number" if types is NUM else " or ".join(t.__name__ for t in types))
            )
            raise error(f"{file}: {name} must be a {want}, got {type(v).__name__} {v!r}")
        if types is NUM:
            v = float(v)
        if check is not None:
            reason = check(v)
            if reason:
                raise error(f"{file}: {name} = {v!r} {reason}")
        out[key] = v
    return out


def _tuple(types) -> tuple:
    return types if isinstance(types, tuple) else (types,)


def check_fields(obj, rules: dict) -> None:
    """A ValueError naming the first field of dataclass ``obj`` whose value a check of ``rules``
    (``{field: check}``) rejects, e.g. ``h = -1 must be > 0``; a tuple field is checked entry by
    entry. What a detector's configuration calls on construction, so that ``--set`` and
    ``with_`` refuse a setting that could not work before anything runs."""
    for name, check in rules.items():
        v = getattr(obj, name)
        for x in v if isinstance(v, tuple) else (v,):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or math.isnan(x):
                raise ValueError(f"{name} = {x!r} must be a number")
            reason = check(x)
            if reason:
                raise ValueError(f"{name} = {x:g} {reason}")


def positive_finite(v):
    return positive(v) or finite(v)


def unit(v):
    """A share in (0, 1]."""
    return None if 0 < v <= 1 else "must be in (0, 1]"


def forgetting(v):
    """A forgetting factor in (0, 1)."""
    return None if 0 < v < 1 else "must be in (0, 1)"


def nonneg_finite(v):
    return nonneg(v) or finite(v)
