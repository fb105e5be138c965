"""The bus's wire format beyond the strict reader (:mod:`.schema`), for the monitor: a batched
loop message's samples, the start event's values, a sample whose numbers are not finite (its
envelope still counts), and the strict-JSON cleaning of what is published. No numerics."""

from __future__ import annotations

import json

from .schema import MessageError


def is_number(x) -> bool:
    """A number (the sample times the alert book takes)."""
    return isinstance(x, (int, float))


def unpack_loops(msg: dict) -> list[tuple[int, object, object, object]]:
    """The samples ``(seq, t, e, u)`` of a checked ``hoid.loops`` message; a MessageError
    (``field``) when its lists differ in length or hold something other than numbers (a
    ``null`` is a non-finite number: that sample is rejected, the others are not)."""
    seqs, t, e, u = msg["seqs"], msg["t"], msg["e"], msg["u"]
    if not (len(seqs) == len(t) == len(e) == len(u)):
        raise MessageError("field", "hoid.loops: seqs, t, e and u must have the same length")
    for q in seqs:
        if type(q) is not int or q < 0:
            raise MessageError("field", f"hoid.loops: a seq must be a non-negative integer, got {q!r}")
    for name, xs in (("t", t), ("e", e), ("u", u)):
        for x in xs:
            if _not_number(x):
                raise MessageError("field", f"hoid.loops.{name} must hold numbers or null, got {x!r}")
    return list(zip(seqs, t, e, u))


#: what a ``hoid.loops`` sample may carry besides t, e and u, as a ``hoid.loop`` names it
LOOPS_EXTRA = ("ft", "y", "Kc", "wc", "button")
TRUTH_FIELDS = ("Ke", "Kedot", "wnm", "zeta_nm", "tau")


def loop_samples(msg: dict) -> list[dict]:
    """The samples of a checked ``hoid.loops`` message as the fields a ``hoid.loop`` of each
    would have (``seq``, ``run``, ``stamp``, ``t``, ``e``, ``u`` and those of ``ft``, ``y``,
    ``Kc``, ``wc``, ``button``, ``truth`` it carries): what a reader of whole samples (the
    recorder's file, the station) takes. A MessageError (``field``) when a list's length is not
    the samples' or it holds something else than numbers (booleans for ``button``)."""
    rows = unpack_loops(msg)
    n = len(rows)
    extra = {k: msg[k] for k in LOOPS_EXTRA if k in msg}
    truth = msg.get("truth") or {}
    for k, xs in (*extra.items(), *((f"truth.{k}", v) for k, v in truth.items())):
        if not isinstance(xs, list) or len(xs) != n:
            raise MessageError("field", f"hoid.loops.{k} must be a list as long as seqs ({n})")
        button = k == "button"
        if any((not isinstance(x, bool)) if button else _not_number(x) for x in xs):
            want = "true/false" if button else "numbers or null"
            raise MessageError("field", f"hoid.loops.{k} must hold {want}")
    unknown = set(truth) - set(TRUTH_FIELDS)
    if unknown:
        raise MessageError("field", f"hoid.loops.truth: unknown field {sorted(unknown)[0]!r}")
    base = {"run": msg.get("run", ""), "stamp": msg.get("stamp")}
    out = []
    for j, (seq, t, e, u) in enumerate(rows):
        m = {**base, "seq": seq, "t": t, "e": e, "u": u, **{k: v[j] for k, v in extra.items()}}
        if truth:
            m["truth"] = {k: v[j] for k, v in truth.items()}
        out.append(m)
    return out


def _not_number(x) -> bool:
    return x is not None and (isinstance(x, bool) or not isinstance(x, (int, float)))


def announced_frequencies(w) -> list[float] | None:
    """The forcing frequencies [rad/s] a start event announces (``forcing_w``), or None (the
    paper's) when absent or not a list of positive finite numbers. From a recorded signal, the
    IV estimates them instead (:func:`hoid_fsim.ident.iv.forcing_frequencies`)."""
    if not isinstance(w, list) or not w or len(w) > 64:
        return None
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x < 1e4 for x in w):
        return None
    return [float(x) for x in w]


def sample_time(dt) -> float | None:
    """The start event's sample time [s], or None when absent or not a number in [1e-4, 1]."""
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 1e-4 <= dt <= 1.0:
        return None
    return float(dt)


def finite_or_none(x: float):
    """A finite float, else None (so that the strict JSON encoder takes its fast path)."""
    return x if x - x == 0.0 else None


def clean(d: dict) -> dict:
    """A copy of ``d`` with its non-finite floats as None (the common, all-finite case is a
    plain copy: this runs for every detector of every estimate message)."""
    for v in d.values():
        if type(v) is float and v - v != 0.0:
            return {k: (finite_or_none(v) if type(v) is float else v) for k, v in d.items()}
    return d.copy()


def loose_envelope(payload: bytes) -> dict | None:
    """The envelope of a sample whose numbers are not finite (None if even that is broken)."""
    try:
        msg = json.loads(payload)
    except ValueError:
        return None
    if not isinstance(msg, dict):
        return None
    seq, run = msg.get("seq"), msg.get("run", "")
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0 or not isinstance(run, str):
        return None
    msg.setdefault("run", "")
    return msg
