"""Checkpoints of one station's monitor state, so that a monitor taking a station over resumes
where the last owner was instead of starting afresh (no I/O; the node moves the bytes).

A checkpoint is one binary blob::

    b"HOIDCKPT" | header length (4 bytes, big-endian) | header (JSON) | pickle(state)

(the pickle compressed with zlib where the header's ``codec`` says ``"zlib"``; the default is
``"raw"``: a monitor's state is mostly floating-point estimates, which zlib shrinks little at
many times the cost of the pickle; docs/scaling.md has the figures)

The header says what the state is, and is read without touching the state:

=============  ==============================================================================
field          meaning
=============  ==============================================================================
``format``     ``"hoid.checkpoint"``
``version``    the blob's layout (:data:`VERSION`); another one is refused
``build``      a hash of the source of the modules whose objects make up the state
               (:func:`build_id`): a monitor of another build refuses it, because the objects
               inside may have other fields
``spec``       a hash of the monitor settings that shape the state (:func:`spec_id`: detectors,
               their settings, nk, lam, dt, estimator): a monitor with other settings refuses it
``kind``       ``"stream"`` (a per-sample monitor's) or ``"bank"`` (a batched monitor's)
``codec``      ``"raw"`` or ``"zlib"``: how the state's pickle is stored
``station``,   the station, its run, the last sample in the state and its time, the member that
``run``,       wrote it and its wall clock
``seq``, ``t``,
``member``,
``stamp``
``final``      (optional) the member lets the station go: the state it hands over at a
               rebalance
=============  ==============================================================================

The state is a pickle, read by :class:`_Restricted`: it builds only classes defined in the
monitor's own packages (``hoid_fsim.detect``, ``.ident``, ``.monitoring``), plain containers and
numeric arrays (written by :class:`_Pickler` as dtype, shape and bytes, and rebuilt with
``numpy.frombuffer``: no numpy reconstructor is called), and refuses any other global. A blob is
at most :data:`MAX_BLOB` bytes and its state at most :data:`MAX_STATE` unpacked. That keeps a
damaged or foreign blob from calling functions; it does not make a checkpoint trustworthy (a
well-formed state with wrong numbers is still wrong numbers): the group's keys are for its
members, and a bus that others can write to needs zenoh's access control (docs/bus.md). Every
refusal is a :class:`CheckpointError` with its ``reason`` (``malformed``, ``version``, ``build``,
``spec``, ``kind``, ``station``, ``refused``) and a sentence saying why.
"""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import struct
import sys
import zlib
from functools import cache
from pathlib import Path

import numpy as np

MAGIC = b"HOIDCKPT"
FORMAT = "hoid.checkpoint"
VERSION = 1
_HEAD = struct.Struct(">I")
_MAX_HEADER = 4096
_FIELDS = (
    *("format", "version", "build", "spec", "kind", "codec"),
    *("station", "run", "seq", "t", "member", "stamp"),
)
CODECS = ("raw", "zlib")
MAX_BLOB = 32 << 20  # [bytes] a checkpoint (a station's state is about 0.25 MB)
MAX_STATE = 64 << 20  # [bytes] its state unpacked
_KINDS = "biufc"  # the array kinds a state holds: bool, int, uint, float, complex
#: the packages whose source makes up a monitor's state (their hash is the build id)
_STATE_PACKAGES = ("detect", "ident", "monitoring")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; ``reason`` is one word, the message a sentence."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


@cache
def build_id() -> str:
    """A hash of the source files of the modules whose objects a monitor's state holds (and of
    the kernels they run), and of numpy's version and the byte order: two monitors of one build
    agree; any change of that code gives another id."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.blake2b(digest_size=8)
    files = sorted(p for pkg in _STATE_PACKAGES for p in (root / pkg).glob("*.py"))
    for p in [root / "kernels.py", root / "params.py", *files]:
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    h.update(f"numpy {np.__version__} {sys.byteorder}".encode())  # the arrays' layout
    return h.hexdigest()


def spec_id(spec) -> str:
    """A hash of the settings of a :class:`~hoid_fsim.monitoring.stream.MonitorSpec` that shape
    a monitor's state (not how a stream is watched: timeouts, ``estimate_every``)."""
    ref = spec.reference
    ref_h = None
    if ref is not None:
        rh = hashlib.blake2b(digest_size=8)
        for k in sorted(ref):
            rh.update(k.encode())
            rh.update(repr(ref[k]).encode() if not hasattr(ref[k], "tobytes") else ref[k].tobytes())
        ref_h = rh.hexdigest()
    body = dict(
        nk=spec.nk,
        lam=spec.lam,
        detectors=list(spec.detectors),
        dt=spec.dt,
        estimator=spec.estimator,
        settings=spec.settings,
        reference=ref_h,
        needs_freqs=spec.needs_freqs,
    )
    text = json.dumps(body, sort_keys=True, default=repr)
    return hashlib.blake2b(text.encode(), digest_size=8).hexdigest()


def pack(header: dict, state, codec: str = "raw") -> bytes:
    """The blob of ``state`` with ``header`` (its ``format``, ``version``, ``build`` and
    ``codec`` are set here)."""
    if codec not in CODECS:
        raise ValueError(f"checkpoint codec {codec!r}: one of {', '.join(CODECS)}")
    head = dict(header, format=FORMAT, version=VERSION, build=build_id(), codec=codec)
    missing = [k for k in _FIELDS if k not in head]
    if missing:
        raise ValueError(f"checkpoint header without {', '.join(missing)}")
    hb = json.dumps(head, separators=(",", ":"), allow_nan=False).encode()
    buf = io.BytesIO()
    _Pickler(buf, protocol=5).dump(state)
    body = buf.getvalue()
    if codec == "zlib":
        body = zlib.compress(body, 1)
    return MAGIC + _HEAD.pack(len(hb)) + hb + body


def header(blob: bytes) -> dict:
    """The header of a checkpoint, checked for form only (the state is not read)."""
    if not isinstance(blob, (bytes, bytearray, memoryview)):
        raise CheckpointError("malformed", f"a checkpoint is bytes, not {type(blob).__name__}")
    if len(blob) > MAX_BLOB:
        raise CheckpointError("malformed", f"a checkpoint of {len(blob)} bytes (at most {MAX_BLOB})")
    blob = bytes(blob)
    n0 = len(MAGIC) + _HEAD.size
    if len(blob) < n0 or blob[: len(MAGIC)] != MAGIC:
        raise CheckpointError("malformed", "not a hoid checkpoint (no HOIDCKPT mark)")
    (n,) = _HEAD.unpack_from(blob, len(MAGIC))
    if n > _MAX_HEADER or len(blob) < n0 + n:
        raise CheckpointError("malformed", f"checkpoint header of {n} bytes in a blob of {len(blob)}")
    try:
        head = json.loads(blob[n0 : n0 + n])
    except (ValueError, UnicodeDecodeError) as exc:
        raise CheckpointError("malformed", f"checkpoint header is not JSON ({exc})") from None
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise CheckpointError("malformed", "checkpoint header of another format")
    if head.get("version") != VERSION:
        raise CheckpointError(
            "version", f"checkpoint format version {head.get('version')!r}; this monitor reads {VERSION}"
        )
    missing = [k for k in _FIELDS if k not in head]
    if missing:
        raise CheckpointError("malformed", f"checkpoint header without {', '.join(missing)}")
    if head["codec"] not in CODECS:
        raise CheckpointError("malformed", f"checkpoint codec {head['codec']!r}; this monitor reads {CODECS}")
    if type(head["seq"]) is not int or head["seq"] < 0:
        raise CheckpointError("malformed", f"checkpoint seq {head['seq']!r} is not a sample number")
    return head


def unpack(blob: bytes, *, spec: str, kind: str, station: str) -> tuple[dict, object]:
    """The header and state of a checkpoint that this monitor can use: of this build, of
    monitor settings hashing to ``spec``, of ``kind`` and ``station``; a
    :class:`CheckpointError` saying why not otherwise."""
    head = header(blob)
    if head["build"] != build_id():
        raise CheckpointError(
            "build", f"checkpoint of another monitor build ({head['build']}; this one is {build_id()})"
        )
    if head["spec"] != spec:
        raise CheckpointError(
            "spec", "checkpoint of a monitor with other settings (detectors, nk, lam or dt)"
        )
    if head["kind"] != kind:
        raise CheckpointError("kind", f"checkpoint of a {head['kind']} monitor; this one is {kind}")
    if head["station"] != station:
        raise CheckpointError("station", f"checkpoint of station {head['station']!r}, not {station!r}")
    (n,) = _HEAD.unpack_from(blob, len(MAGIC))
    try:
        raw = bytes(blob[len(MAGIC) + _HEAD.size + n :])
        if head["codec"] == "zlib":
            z = zlib.decompressobj()
            raw = z.decompress(raw, MAX_STATE)
            if z.unconsumed_tail:
                raise CheckpointError("malformed", f"checkpoint state over {MAX_STATE} bytes unpacked")
        state = _Restricted(io.BytesIO(raw)).load()
    except CheckpointError:
        raise
    except Exception as exc:  # a damaged body: zlib, pickle or a constructor refused it
        raise CheckpointError(
            "malformed", f"checkpoint state unreadable ({type(exc).__name__}: {exc})"
        ) from None
    return head, state


_PLAIN = {
    ("array", "array"),
    ("array", "_array_reconstructor"),
    ("collections", "deque"),
    ("collections", "OrderedDict"),
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "complex"),
}
_OWN = tuple(f"hoid_fsim.{p}." for p in _STATE_PACKAGES)


def _array(dtype: str, shape: tuple, data: bytes) -> np.ndarray:
    """A numeric array from its dtype string, shape and bytes (what :class:`_Pickler` wrote)."""
    try:
        dt = np.dtype(dtype)
        shape = tuple(int(k) for k in shape)
    except (TypeError, ValueError):
        raise CheckpointError("malformed", f"checkpoint array of dtype {dtype!r}, shape {shape!r}") from None
    if dt.kind not in _KINDS or dt.fields is not None or dt.subdtype is not None or min(shape, default=0) < 0:
        raise CheckpointError(
            "refused", f"checkpoint array of dtype {dtype!r}, which a monitor state never holds"
        )
    if not isinstance(data, bytes) or len(data) != int(np.prod(shape)) * dt.itemsize:
        raise CheckpointError("malformed", f"checkpoint array of shape {shape} with {len(data)} bytes")
    return np.frombuffer(data, dt).reshape(shape).copy()


def _scalar(dtype: str, data: bytes):
    """A numpy scalar (as :func:`_array`, shape ())."""
    return _array(dtype, (), data)[()]


class _Pickler(pickle.Pickler):
    """Writes numpy arrays and scalars as (dtype, shape, bytes), read back by :func:`_array`."""

    def reducer_override(self, obj):
        if isinstance(obj, np.ndarray):
            if obj.dtype.kind not in _KINDS or type(obj) is not np.ndarray:
                raise ValueError(f"a monitor state holds numeric arrays only, not {obj.dtype} {type(obj)}")
            return _array, (obj.dtype.str, obj.shape, np.ascontiguousarray(obj).tobytes())
        if isinstance(obj, np.generic):
            if obj.dtype.kind not in _KINDS:
                raise ValueError(f"a monitor state holds numeric scalars only, not {obj.dtype}")
            return _scalar, (obj.dtype.str, obj.tobytes())
        return NotImplemented


class _Restricted(pickle.Unpickler):
    """An unpickler that builds the monitor's own classes and data only (see the module
    docstring): a function, or a class from anywhere else, is refused."""

    def find_class(self, module: str, name: str):
        if (module, name) in _PLAIN:
            return super().find_class(module, name)
        if module == __name__ and name in ("_array", "_scalar"):
            return globals()[name]
        if module.startswith(_OWN) and "." not in name:
            obj = super().find_class(module, name)
            # a class defined there (not one its module imports from elsewhere)
            if isinstance(obj, type) and getattr(obj, "__module__", "") == module:
                return obj
        raise CheckpointError(
            "refused", f"checkpoint state names {module}.{name}, which a monitor state never holds"
        )
