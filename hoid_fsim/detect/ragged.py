"""The batched (ragged) form a detector may offer, for the batched monitor
(:class:`~hoid_fsim.monitoring.bank.MonitorBank`; no I/O).

A detector that has one answers ``ragged(n)`` with an object that keeps the state of ``n``
streams in rows of shared arrays (a :class:`Rows`) and advances every stream's queued block in
one compiled call; the numbers are those of the per-sample detector fed the same input, bit for
bit (``tests/test_bank.py``). A detector without one (or whose ``ragged`` returns None) runs per
sample on each block. The two kinds, by what the detector reads (its ``loop`` flag; the contract
are :class:`~hoid_fsim.contracts.RaggedOnEstimates` and
:class:`~hoid_fsim.contracts.RaggedOnLoop`):

- on estimates: ``run(slot, off, cnt, rows_by_lam) -> out``, ``clocks(slot)`` (sample count,
  alarm index, onset index per slot) and ``view(out, r, alarm, t_alarm, t_d)``;
- on the loop's samples: ``run(slot, off, cnt, e, u) -> (stat, {slot: [event rows]})``,
  ``event(row, dt, t0)`` and ``h``.
"""

from __future__ import annotations

import numpy as np

from ..ident.rls import FIELDS
from ..params import PARAMS

#: a parameter's column in an estimate row
FIELD = {p: FIELDS.index(p) for p in PARAMS}


class Rows:
    """Arrays with one row per stream (slot), each row started from a fresh one-stream state."""

    def __init__(self, fresh: list[np.ndarray], n: int):
        self.fresh = fresh  # arrays of leading size 1
        self.arrays = [np.repeat(a, n, axis=0) for a in fresh]

    def grow(self, n: int) -> None:
        new = [np.repeat(a, n, axis=0) for a in self.fresh]
        for a, old in zip(new, self.arrays):
            a[: old.shape[0]] = old
        self.arrays = new

    def reset(self, k: int) -> None:
        for a, f in zip(self.arrays, self.fresh):
            a[k] = f[0]
