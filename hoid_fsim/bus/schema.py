"""Message schemas of the bus: JSON objects with a common envelope (no I/O).

Every payload is one JSON object::

    {"schema": "hoid.loop", "version": 1, "seq": 42, "stamp": 1765745040.123, "run": "a1b2c3",
     ... the schema's fields ...}

``seq`` counts the messages of one publisher on one key from 0; ``stamp`` is the sender's wall
clock [s since the Unix epoch]; ``run`` names the run a message belongs to (a new ``run`` resets
sequence tracking). Non-finite numbers are written as ``null`` (strict JSON, readable by any
zenoh client); a reader gets ``None``. The zenoh encoding is ``application/json;SCHEMA/VERSION``.

:func:`decode` checks everything and raises :class:`MessageError` with a ``reason`` that the
monitor counts: ``malformed`` (not a JSON object), ``schema`` (unknown schema name), ``version``,
``field`` (a missing or mistyped field), ``nonfinite`` (NaN / Inf / null where a number is needed).

Versions: a schema's ``version`` changes when its meaning does (:data:`VERSIONS`); a reader
accepts the versions in :data:`READS` and refuses any other with reason ``version`` and a
message naming both, so an older reader refuses a newer message clearly instead of misreading it.
"""

from __future__ import annotations

import json
import math
import time

VERSION = 1  # every schema's version but those in VERSIONS
#: schemas at a later version. ``hoid.alert`` v2 adds the adaptation lifecycle: ``id``, ``state``
#: (``raised`` / ``settled``), ``n``, ``before``, ``after``, ``t_settled``. ``hoid.loops`` v2 adds
#: the rest of each sample a sim sends: ``ft``, ``y``, ``Kc``, ``wc``, ``button``, ``truth``.
VERSIONS = {"hoid.alert": 2, "hoid.loops": 2}
#: versions a reader accepts: an alert of v1 (no lifecycle fields) is still read, and so are
#: loops of v1 (t, e and u only)
READS = {"hoid.alert": (1, 2), "hoid.loops": (1, 2)}
REASONS = ("malformed", "schema", "version", "field", "nonfinite")

# field -> (kind, required). kind: "num" finite float, "num?" float or None (non-finite allowed),
# "int" non-negative int, "bool", "str", "obj" (dict), "list", "any"
SCHEMAS: dict[str, dict[str, tuple[str, bool]]] = {
    "hoid.stick": {
        "u": ("num", True),
        "button": ("bool", False),
        "ref": ("int", False),
        "truth": ("obj", False),
        "source": ("str", False),
        "presses": ("int", False),
    },
    "hoid.display": {"i": ("int", True), "t": ("num", True), "e": ("num", True)},
    "hoid.loop": {
        "t": ("num", True),
        "e": ("num", True),
        "u": ("num", True),
        "ft": ("num?", False),
        "y": ("num?", False),
        "Kc": ("num?", False),
        "wc": ("num?", False),
        "button": ("bool", False),
        "truth": ("obj", False),
    },
    # several loop samples in one message (hoid/S/loops), each with its own sequence number: a
    # sim may send these instead of one hoid.loop per sample (the monitor reads both)
    "hoid.loops": {
        "seqs": ("list", True),
        "t": ("list", True),
        "e": ("list", True),
        "u": ("list", True),
        "ft": ("list", False),
        "y": ("list", False),
        "Kc": ("list", False),
        "wc": ("list", False),
        "button": ("list", False),
        "truth": ("obj", False),
    },
    "hoid.estimate": {
        "sample": ("int", True),
        "t": ("num", True),
        "status": ("str", True),
        "Ke": ("num?", True),
        "Kedot": ("num?", True),
        "wnm": ("num?", True),
        "zeta_nm": ("num?", True),
        "tau": ("num?", True),
        "detectors": ("obj", False),
    },
    "hoid.alert": {
        "kind": ("str", True),
        "severity": ("str", True),
        "text": ("str", True),
        "t": ("num?", False),
        "detector": ("any", False),
        "t_d": ("num?", False),
        "t_alarm": ("num?", False),
        "id": ("str", False),
        "state": ("str", False),
        "n": ("int", False),
        "before": ("obj", False),
        "after": ("obj", False),
        "t_settled": ("num?", False),
    },
    "hoid.event": {"kind": ("str", True), "t": ("num?", False)},
    "hoid.status": {},
}
MAX_LIST = 10_000  # entries of a list field
SEVERITIES = ("info", "notice", "warning", "critical")


_FIELDS = {n: tuple((f, k, r) for f, (k, r) in fs.items()) for n, fs in SCHEMAS.items()}
_MISSING = object()


def _finite(x) -> bool:
    """A finite float, or an int a float can hold (exact types: a bool is not a number)."""
    t = type(x)
    if t is float:
        return x - x == 0.0
    return t is int and -1e308 < x < 1e308


class MessageError(ValueError):
    """A payload that is not a valid message; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


def finite_or_null(v):
    """Non-finite floats -> None, recursively (strict JSON)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: finite_or_null(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [finite_or_null(x) for x in v]
    if hasattr(v, "item"):  # numpy scalar
        return finite_or_null(v.item())
    return v


def make(schema: str, seq: int, run: str = "", stamp: float | None = None, **fields) -> dict:
    if schema not in SCHEMAS:
        raise ValueError(f"unknown schema {schema!r}")
    msg = {
        "schema": schema,
        "version": version_of(schema),
        "seq": int(seq),
        "stamp": time.time() if stamp is None else float(stamp),
        "run": run,
    }
    msg.update(fields)
    return msg


try:  # a fast, strict JSON library when installed (a dependency; json is the fallback)
    import orjson
except ImportError:  # pragma: no cover
    orjson = None  # type: ignore[assignment]


def loads(payload):
    """JSON -> Python. orjson first; what it refuses (NaN / Infinity tokens, integers beyond 64
    bits, nesting deeper than 1024, ...) goes to the standard parser, which decides exactly as
    before (so every rejection reason stays the same)."""
    if orjson is not None:
        try:
            return orjson.loads(payload)
        except orjson.JSONDecodeError:
            pass
    return json.loads(payload)


def encode(msg: dict) -> bytes:
    """A message dict -> strict JSON bytes (NaN / Inf become null)."""
    if orjson is not None:
        try:
            return orjson.dumps(msg)  # writes NaN / Inf as null, like finite_or_null
        except TypeError:  # numpy scalars, integers beyond 64 bits...: the standard encoder
            pass
    try:
        return json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:  # a non-finite number somewhere: clean (slower path)
        return json.dumps(finite_or_null(msg), allow_nan=False, separators=(",", ":")).encode()


def version_of(schema: str) -> int:
    """The version this writer writes ``schema`` in."""
    return VERSIONS.get(schema, VERSION)


def encoding_for(schema: str) -> str:
    return f"application/json;{schema}/{version_of(schema)}"


def _bad_float(v) -> bool:
    return isinstance(v, bool) or not isinstance(v, (int, float))


def check(msg, schema: str | None = None) -> dict:
    """Validate a decoded message (a dict); returns it; raises :class:`MessageError`."""
    if not isinstance(msg, dict):
        raise MessageError("malformed", f"a message is a JSON object, got {type(msg).__name__}")
    name = msg.get("schema")
    if name not in SCHEMAS:
        raise MessageError("schema", f"unknown schema {name!r}")
    if schema is not None and name != schema:
        raise MessageError("schema", f"expected {schema!r} on this key, got {name!r}")
    v = msg.get("version")
    ok = READS.get(name, (VERSION,))
    if isinstance(v, bool) or v not in ok:
        raise MessageError("version", f"{name} version {v!r} not supported (this reader: "
                                      f"{', '.join(map(str, ok))})")  # fmt: skip
    seq = msg.get("seq")
    if type(seq) is not int or seq < 0:
        raise MessageError("field", f"seq must be a non-negative integer, got {seq!r}")
    st = msg.get("stamp")
    if not _finite(st):
        raise MessageError("field", f"stamp must be a finite number, got {st!r}")
    if type(msg.get("run", "")) is not str:
        raise MessageError("field", "run must be a string")
    for f, kind, required in _FIELDS[name]:
        x = msg.get(f, _MISSING)
        if x is _MISSING:
            if required:
                raise MessageError("field", f"{name}: missing field {f!r}")
            continue
        if kind == "num":
            if _finite(x):  # the common case
                continue
            if x is None:
                raise MessageError("nonfinite", f"{name}.{f} is null")
            if _bad_float(x):
                raise MessageError("field", f"{name}.{f} must be a number, got {x!r}")
            raise MessageError("nonfinite", f"{name}.{f} = {str(x)[:40]}")
        elif kind == "num?":
            if x is not None and _bad_float(x):
                raise MessageError("field", f"{name}.{f} must be a number or null, got {x!r}")
        elif kind == "int":
            if isinstance(x, bool) or not isinstance(x, int) or x < 0:
                raise MessageError("field", f"{name}.{f} must be a non-negative integer, got {x!r}")
        elif kind == "bool":
            if not isinstance(x, bool) and x not in (0, 1):
                raise MessageError("field", f"{name}.{f} must be true/false, got {x!r}")
        elif kind == "str":
            if not isinstance(x, str):
                raise MessageError("field", f"{name}.{f} must be a string, got {x!r}")
        elif kind == "list":
            if not isinstance(x, list) or len(x) > MAX_LIST:
                raise MessageError("field", f"{name}.{f} must be a list of at most {MAX_LIST}")
        elif kind == "obj":
            if not isinstance(x, dict):
                raise MessageError("field", f"{name}.{f} must be an object, got {x!r}")
    return msg


def decode(payload: bytes | str, schema: str | None = None) -> dict:
    """Bytes from the bus -> a checked message dict (see :func:`check`)."""
    try:
        msg = loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise MessageError("malformed", f"not JSON ({exc.__class__.__name__}: {str(exc)[:60]})") from None
    return check(msg, schema)


def view_kind(view: dict) -> str:
    """``"band"`` (:class:`~hoid_fsim.contracts.BandView`) or ``"statistic"``
    (:class:`~hoid_fsim.contracts.StatisticView`): the shape of one detector's view in
    ``hoid.estimate``'s ``detectors`` (recordings of schema v1 carry no kind field, so the shape
    is told by its keys)."""
    return "band" if "center" in view else "statistic"
