"""Checkpoints of a station's monitor state (hoid_fsim.monitoring.checkpoint) and the takeover
that resumes from one (hoid_fsim.monitoring.handover, MonitorNode): a station continued from a
checkpoint gives the messages the uninterrupted one gives, bit for bit; a fresh start does not
see a change the resumed one sees; a checkpoint it cannot use is refused with its reason."""

from __future__ import annotations

import pickle
import time
import zlib

import pytest
from busutil import gain_steps

from hoid_fsim.bus.schema import encode, make
from hoid_fsim.monitoring import checkpoint as ck
from hoid_fsim.monitoring.handover import Handover
from hoid_fsim.monitoring.station import Ownership, StationBank, StationMonitor
from hoid_fsim.monitoring.stream import monitor_factory

N = 6000  # 60 s at 100 Hz: gain_steps changes the gain x3 at 40 s
CUT = 3700  # the takeover, 3 s before the change


@pytest.fixture(scope="module")
def stream():
    e, u = gain_steps(N, seed=2)
    return [encode(make("hoid.loop", i, "run1", t=i * 0.01, e=float(e[i]), u=float(u[i]))) for i in range(N)]


@pytest.fixture(scope="module")
def spec():
    return monitor_factory(keep=False, detectors=("LOOP-W", "CUSUM", "MA-Kedot"), estimate_every=10)


def feed(target, payloads, bank=None, block=10):
    """The messages of feeding ``payloads`` to a StationMonitor (or a StationBank's ``s1``,
    flushed every ``block`` samples)."""
    out = []
    for i, p in enumerate(payloads):
        if bank is None:
            out += target.on_loop(p, 0.0)
        else:
            bank.feed("s1", p, 0.0)
            if i % block == block - 1:
                out += [m for _, o in bank.flush() for m in o]
    if bank is not None:
        out += [m for _, o in bank.flush() for m in o]
    return out


def header(st, spec, kind):
    return dict(kind=kind, spec=ck.spec_id(spec), station="s1", run=st.run, seq=st.last_seq, t=st.last_t,
                member="m1", stamp=time.time())  # fmt: skip


def adaptations(out):
    return [(m["id"], m["state"], m["t_alarm"]) for t, m in out if t == "alert" and m["kind"] == "adaptation"]


def test_a_station_continued_from_its_checkpoint_gives_the_same_messages(stream, spec):
    a = StationMonitor("s1", spec)
    feed(a, stream[:CUT])
    blob = ck.pack(header(a, spec, "stream"), a.state())
    head, state = ck.unpack(blob, spec=ck.spec_id(spec), kind="stream", station="s1")
    assert head["seq"] == CUT - 1 and head["run"] == "run1"
    b = StationMonitor("s1", spec)
    b.restore(state, now=0.0)
    rest_a, rest_b = feed(a, stream[CUT:]), feed(b, stream[CUT:])
    assert rest_b == rest_a
    assert adaptations(rest_a), "the change at 40 s is alerted"  # the comparison is not of nothing
    assert b.status()["accepted"] == N


def test_a_fresh_start_misses_the_change_that_the_resumed_one_alerts(stream, spec):
    """The blind spot a checkpoint removes: started afresh 3 s before the change, the
    detectors are still learning their reference when it comes."""
    a = StationMonitor("s1", spec)
    feed(a, stream[:CUT])
    fresh = StationMonitor("s1", spec)
    resumed = StationMonitor("s1", spec)
    resumed.restore(pickle.loads(pickle.dumps(a.state())), now=0.0)
    got = adaptations(feed(resumed, stream[CUT:]))
    missed = adaptations(feed(fresh, stream[CUT:]))
    first = min(t for _, state, t in got if state == "raised")
    assert 40.0 <= first < 55.0
    assert not any(state == "raised" and t < first + 1.0 for _, state, t in missed), (got, missed)
    print(f"resumed: first alarm at {first:.2f} s; fresh: {[t for _, s, t in missed if s == 'raised']}")


def test_a_bank_slot_continued_from_its_checkpoint_gives_the_same_messages(stream, spec):
    a = StationBank(spec)
    feed(None, stream[:CUT], bank=a)
    blob = ck.pack(header(a.stations["s1"], spec, "bank"), a.state("s1"))
    _, state = ck.unpack(blob, spec=ck.spec_id(spec), kind="bank", station="s1")
    b = StationBank(spec)
    b.station("other")  # s1 gets another slot than in a
    b.restore("s1", state, now=0.0)
    rest_a, rest_b = feed(None, stream[CUT:], bank=a), feed(None, stream[CUT:], bank=b)
    assert rest_b == rest_a and adaptations(rest_a)


def test_checkpoints_that_cannot_be_used_are_refused_with_their_reason(stream, spec):
    a = StationMonitor("s1", spec)
    feed(a, stream[:500])
    blob = ck.pack(header(a, spec, "stream"), a.state())
    sid = ck.spec_id(spec)

    def refused(b, **kw):
        with pytest.raises(ck.CheckpointError) as exc:
            ck.unpack(b, **{**dict(spec=sid, kind="stream", station="s1"), **kw})
        return exc.value.reason, str(exc.value)

    other = monitor_factory(keep=False, detectors=("CUSUM",))
    assert refused(blob, spec=ck.spec_id(other))[0] == "spec"
    assert refused(blob, kind="bank") == ("kind", "checkpoint of a stream monitor; this one is bank")
    assert refused(blob, station="s2")[0] == "station"
    assert refused(b"garbage")[0] == "malformed"
    assert refused(blob[:60])[0] == "malformed"
    assert refused(blob[:-40])[0] == "malformed"  # a truncated state
    n = int.from_bytes(blob[8:12], "big")
    head = blob[12 : 12 + n]
    for field, value, reason in (
        (b'"version":1', b'"version":9', "version"),
        (f'"build":"{ck.build_id()}"'.encode(), b'"build":"0000000000000000"', "build"),
    ):
        assert field in head
        h2 = head.replace(field, value)
        assert refused(blob[:8] + len(h2).to_bytes(4, "big") + h2 + blob[12 + n :])[0] == reason

    class Evil:  # a pickle that would run a command when read
        def __reduce__(self):
            import os

            return (os.system, ("touch /tmp/hoid-ckpt-pwned",))

    evil = blob[: 12 + n] + pickle.dumps({"x": Evil()})
    reason, text = refused(evil)
    assert reason == "refused" and "system" in text
    zipped = ck.pack(header(a, spec, "stream"), a.state(), codec="zlib")
    assert ck.unpack(zipped, spec=sid, kind="stream", station="s1")[1].keys() == a.state().keys()
    nz = int.from_bytes(zipped[8:12], "big")
    reason, text = refused(zipped[: 12 + nz] + zlib.compress(pickle.dumps({"x": Evil()})))
    assert reason == "refused" and "system" in text


def test_a_state_that_would_call_numpy_or_foreign_code_or_unpack_too_far_is_refused(stream, spec):
    """The state's pickle may name the monitor's own classes, plain containers and numeric
    arrays (as dtype, shape, bytes) only: numpy's own reconstructors, an object array, a class
    that a state module merely imports, and a state that unpacks past MAX_STATE are refused."""
    import numpy as np

    a = StationMonitor("s1", spec)
    feed(a, stream[:300])
    sid = ck.spec_id(spec)
    blob = ck.pack(header(a, spec, "stream"), a.state())
    n = int.from_bytes(blob[8:12], "big")

    def refused(body, codec="raw"):
        head = blob[12 : 12 + n].replace(b'"codec":"raw"', f'"codec":"{codec}"'.encode())
        b = blob[:8] + len(head).to_bytes(4, "big") + head + body
        with pytest.raises(ck.CheckpointError) as exc:
            ck.unpack(b, spec=sid, kind="stream", station="s1")
        return exc.value.reason, str(exc.value)

    # numpy's own pickle of an array (its reconstructor builds any dtype, objects included)
    assert refused(pickle.dumps({"x": np.zeros(3)}))[0] == "refused"

    # an object array in our own form
    class Call:  # a pickle that calls ck._array with these arguments when read
        def __init__(self, *args):
            self.args = args

        def __reduce__(self):
            return ck._array, self.args

    assert refused(pickle.dumps({"x": Call("|O", (1,), b"\0" * 8)}))[0] == "refused"
    assert refused(pickle.dumps({"x": Call("<f8", (4,), b"\0" * 8)}))[0] == "malformed"  # bytes short
    assert "Path" in refused(pickle.dumps(ck.Path))[1]  # imported by checkpoint.py, not defined there
    bomb = zlib.compress(b"\0" * (ck.MAX_STATE + 1), 9)
    assert refused(bomb, codec="zlib") == (
        "malformed",
        f"checkpoint state over {ck.MAX_STATE} bytes unpacked",
    )
    with pytest.raises(ck.CheckpointError, match="at most"):
        ck.header(b"HOIDCKPT" + bytes(ck.MAX_BLOB))
    # and the real state, numpy arrays and scalars in it, comes back equal
    _, state = ck.unpack(blob, spec=sid, kind="stream", station="s1")
    b = StationMonitor("s1", spec)
    b.restore(state, now=0.0)
    assert feed(b, stream[300:400]) == feed(a, stream[300:400])


def test_a_bank_station_whose_slot_state_does_not_fit_is_left_fresh(stream, spec):
    a = StationBank(spec)
    feed(None, stream[:300], bank=a)
    state = a.state("s1")
    state["monitor"]["rows"] = [r[:-1] for r in state["monitor"]["rows"]]  # one array short
    b = StationBank(spec)
    with pytest.raises(ck.CheckpointError):
        b.restore("s1", state, now=0.0)
    assert "s1" not in b.stations  # not half restored: the next sample starts it afresh
    out = feed(None, stream[:50], bank=b)
    assert b.stations["s1"].last_seq == 49 and any(t == "estimate" for t, _ in out)


def test_a_restored_station_refuses_state_of_another_shape(spec):
    st = StationMonitor("s1", spec)
    with pytest.raises(ck.CheckpointError):
        st.restore({"run": "x"}, now=0.0)
    assert st.run is None  # nothing changed


def test_the_heir_resumes_from_the_owners_checkpoint_and_replays_what_came_since(stream, spec):
    """Handover alone (no bus): the heir keeps the owner's checkpoint and the messages since,
    and the station it resumes gives what the owner would have given."""
    own = Ownership("m2", ["m1", "m2"])
    st_name = next(s for s in (f"s{k}" for k in range(50)) if own.owner(s) == "m1")
    assert own.heir(st_name) == "m2"
    owner = StationMonitor(st_name, spec)
    feed(owner, stream[:3000])
    h1 = Handover(spec, "stream", "m1", every=5.0)
    h2 = Handover(spec, "stream", "m2", every=5.0)
    blob = h1.pack(st_name, owner.run, owner.last_seq, owner.last_t, owner.state(), time.time())
    assert h2.checkpoint(st_name, blob, now=30.0)
    assert not h2.checkpoint("s-other", blob, now=30.0) and h2.rejected == {"station": 1}
    for i in range(2990, CUT):  # what the heir heard since shortly before the checkpoint
        h2.foreign(st_name, "loop", stream[i], now=30.0 + (i - 2990) * 0.01)
    feed(owner, stream[3000:CUT])
    heir = StationMonitor(st_name, spec)
    text, replay = h2.resume(st_name, lambda state: heir.restore(state, now=37.0), now=37.0)
    assert text.startswith("resumed from m1's checkpoint at sample 2999") and len(replay) == CUT - 2990
    feed(heir, [p for _, p in replay])
    assert heir.last_seq == owner.last_seq == CUT - 1
    assert heir.rejected["duplicate"] == 10  # the 10 before the checkpoint, dropped
    assert feed(heir, stream[CUT:]) == feed(owner, stream[CUT:])


def test_a_station_coming_at_a_rebalance_waits_for_the_final_checkpoint_or_the_grace(stream, spec):
    owner = StationMonitor("s1", spec)
    feed(owner, stream[:500])
    h1 = Handover(spec, "stream", "m1")
    h2 = Handover(spec, "stream", "m2", grace=1.0)
    assert not h2.ready("s1", "m1", now=10.0) and not h2.ready("s1", "m1", now=10.5)
    periodic = h1.pack("s1", owner.run, owner.last_seq, owner.last_t, owner.state(), time.time())
    assert h2.checkpoint("s1", periodic, now=10.6) and not h2.ready("s1", "m1", now=10.6)
    final = h1.pack("s1", owner.run, owner.last_seq, owner.last_t, owner.state(), time.time(), final=True)
    assert h2.checkpoint("s1", final, now=10.7) and h2.ready("s1", "m1", now=10.7)
    # no final checkpoint: the station is taken after the grace, not before
    assert not h2.ready("s2", "m1", now=20.0) and not h2.ready("s2", "m1", now=20.99)
    assert h2.ready("s2", "m1", now=21.0)


def test_a_notice_after_a_rebalance_says_which_stations_no_state_comes_of(stream, spec):
    """The member that lets stations go names them in its notice: a joiner of the same view takes
    every other station at once (its old owner never watched it: no wait, no takeover alert), and
    one that was named but whose final checkpoint is not here is taken with an alert that says so.
    A notice of another view (a third member joining at once, or one from before a member left
    and came back) does not end the wait."""
    view = {"m1", "m2"}
    h2 = Handover(spec, "stream", "m2", grace=5.0)
    m1 = Handover(spec, "stream", "m1")
    assert not h2.ready("s1", "m1", now=10.0, members=view)
    assert h2.noticed(m1.notice({"m1"}, {}))  # a view without this member
    assert not h2.ready("s1", "m1", now=10.1, members=view)
    assert h2.noticed(m1.notice({"m1", "m2", "m3"}, {}))  # a view with a third member
    assert not h2.ready("s1", "m1", now=10.1, members=view)
    assert h2.noticed(m1.notice(view, {"m2": ["s3"], "m3": ["s1"]}))
    assert h2.ready("s1", "m1", now=10.2, members=view) and h2.ready("s2", "m1", now=10.2, members=view)
    assert h2.resume("s1", lambda state: None, now=10.2)[0] is None
    assert h2.ready("s3", "m1", now=10.2, members=view)
    assert h2.resume("s3", lambda state: None, now=10.2)[0] == (
        "estimator restarted (its final checkpoint from m1 was lost)"
    )
    # only m1's notice speaks for m1
    assert not h2.ready("s4", "m5", now=10.3, members=view)
    assert h2.ready("s4", "m5", now=15.3, members=view)
    assert h2.resume("s4", lambda state: None, now=15.3)[0] == (
        "estimator restarted (no checkpoint of it from m5 within 5 s)"
    )
    for bad in (b"{", b"[]", b'{"member": "m1"}', b'{"member": "m1", "members": 3, "handed": {}}'):
        assert not h2.noticed(bad)
    assert h2.rejected["notice"] == 4
    assert h2.ready("s5", "m1", now=20.0, members=view)  # the malformed ones changed nothing
    # m1 leaves: its notice goes; back in the same view, its stations wait for a new one
    h2.forget({"m2"})
    h2.forget(view)
    assert not h2.ready("s6", "m1", now=30.0, members=view)
    h2.forget(view)  # a view that stays keeps the notice of it
    assert h2.noticed(m1.notice(view, {}))
    h2.forget(view)
    assert h2.ready("s6", "m1", now=30.1, members=view)
