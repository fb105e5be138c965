"""The alert book's block path (``AlertBook.samples``, what the batched monitor calls) against
its per-sample path (``AlertBook.sample``): the same alerts, settled at the same samples."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from hoid_fsim.detect.event import DetectionEvent
from hoid_fsim.detect.lifecycle import AlertBook
from hoid_fsim.ident.d2c import Status


def test_blocks_of_samples_settle_the_alerts_of_samples_one_by_one():
    rng = np.random.default_rng(5)
    n = 9000
    t = np.round(np.arange(n) * 0.01, 10)
    X = rng.normal(size=(n, 4)) * [0.01, 0.01, 1.0, 0.1] + [0.05, 0.04, 11.0, 0.35]
    X[rng.random(n) < 0.05] = np.nan  # unusable estimates
    # detections: two seen at the same sample (they settle together), one raised while
    # another is open, one past the ring's 40 s
    raises = {1500: ["A", "B"], 1800: ["C"], 5200: ["A"], 8990: ["B"]}
    ref, got = AlertBook("r", 0.01, settle=2.0), AlertBook("r", 0.01, settle=2.0)
    ref_out, got_out = [], []
    for i in range(n):
        x = SimpleNamespace(
            Ke=X[i, 0], Kedot=X[i, 1], wnm=X[i, 2], zeta_nm=X[i, 3],
            status=Status.OK if np.isfinite(X[i]).all() else Status.NEG_REAL_POLE,
        )  # fmt: skip
        ref_out += [(i, a) for a in ref.sample(float(t[i]), x)]
        for name in raises.get(i, ()):
            ref_out.append((i, ref.raise_(name, DetectionEvent(t_d=t[i] - 0.5, t_alarm=t[i]), t[i])))
    i = 0
    while i < n:  # blocks of random length that end where a detection is raised
        k = int(rng.integers(1, 300))
        end = min(n, i + k, *(r + 1 for r in raises if r >= i))
        got_out += [(i + j, a) for j, a in got.samples(list(t[i:end]), X[i:end])]
        for name in raises.get(end - 1, ()):
            r = end - 1
            got_out.append((r, got.raise_(name, DetectionEvent(t_d=t[r] - 0.5, t_alarm=t[r]), t[r])))
        i = end
    settled = [a for _, a in ref_out if a["state"] == "settled"]
    assert len(settled) == 4  # the one raised 0.1 s before the end never settles
    assert [i for i, _ in got_out] == [i for i, _ in ref_out]
    assert [a for _, a in got_out] == [a for _, a in ref_out]
    assert list(got.alerts.values()) == list(ref.alerts.values())


def test_a_checkpoint_of_the_book_holds_its_ring_alone():
    """Blocks wait for the ring in a list; a pickle (what a monitor's checkpoint holds) writes
    them into the ring first, so a checkpoint is no larger than the ring and the book it
    restores continues as the original."""
    import pickle

    rng = np.random.default_rng(2)
    t = np.round(np.arange(3000) * 0.01, 10)
    X = rng.normal(size=(3000, 4))
    ref, book = AlertBook("r", 0.01), AlertBook("r", 0.01)
    for i in range(3000):
        ref._record(float(t[i]), [float(v) for v in X[i]])
    for i in range(0, 3000, 10):
        book.samples(list(t[i : i + 10]), X[i : i + 10])
    assert book._pend_t  # blocks are pending
    copy = pickle.loads(pickle.dumps(book))
    assert copy._pend_t == [] and copy._pend_x == []
    assert np.array_equal(copy._t, ref._t, equal_nan=True) and np.array_equal(copy._x, ref._x, equal_nan=True)
    ev = DetectionEvent(t_d=25.0, t_alarm=26.0)
    assert copy.raise_("A", ev, 26.0) == ref.raise_("A", ev, 26.0)


def test_alerts_settled_in_one_block_are_stored_in_the_per_sample_order():
    """Two open alerts that settle in one block, the later-raised one first (the clock stepped
    back between the raises): the book lists them as the per-sample path does."""
    x = [0.05, 0.04, 11.0, 0.35]
    ref, got = AlertBook("r", 0.01, settle=2.0), AlertBook("r", 0.01, settle=2.0)
    for b in (ref, got):
        b._record(5.0, x)
        b.raise_("A", DetectionEvent(t_d=4.9, t_alarm=5.0), 5.0)
        b._record(3.0, x)
        b.raise_("B", DetectionEvent(t_d=2.9, t_alarm=3.0), 3.0)
    ts = [5.5, 7.5]
    r = [(i, a["id"]) for i, t in enumerate(ts) for a in ref._record(t, x)]
    g = [(i, a["id"]) for i, a in got.samples(ts, np.array([x, x]))]
    assert g == r == [(0, "r:B:1"), (1, "r:A:1")]
    assert list(got.alerts) == list(ref.alerts)
