"""Monitors that cover for each other (``monitor --group``) on a real hub on 127.0.0.1: a killed
monitor's stations are watched again by the others, with a monitor_takeover alert; the new
owner resumes each from the old one's checkpoint, so its first estimate is a usable one."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from busutil import SENDER, Hub, Listener, node, status, stop

from hoid_fsim.monitoring.station import Ownership
from hoid_fsim.nodes.stack import NODE_CMD

pytestmark = pytest.mark.bus

STATIONS = [f"st{k}" for k in range(8)]


def sender(endpoint, stations):
    import os

    here = os.path.dirname(os.path.abspath(__file__))
    return subprocess.Popen([sys.executable, "-c", SENDER, endpoint, ",".join(stations), here])


def _teardown(snd, lst, est, mons, hub):
    if snd is not None:
        snd.kill()
        snd.wait()
    lst.close()
    est.close()
    stop(*mons.values())
    hub.stop()


def test_rendezvous_moves_only_the_leavers_stations():
    members = [f"m{k}" for k in range(4)]
    st = [f"s{k}" for k in range(400)]
    full = Ownership("m0", members)
    owners = {s: full.owner(s) for s in st}
    counts = {m: sum(1 for s in st if owners[s] == m) for m in members}
    assert min(counts.values()) > 60, counts  # an even share (100 each), roughly
    less = Ownership("m1", ["m0", "m1", "m3"])
    for s in st:
        if owners[s] != "m2":
            assert less.owner(s) == owners[s]
        else:
            assert less.owner(s) != "m2"
    assert Ownership("x", ["a", "b"]).owner("s1") == Ownership("a", ["b", "x"]).owner("s1")  # any viewpoint


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["per-sample", "batch"])
def test_a_killed_monitors_stations_are_taken_over_within_2_s(mode):
    """...and resumed from their checkpoints (every 1 s here): no warm-up after the takeover."""
    hub = Hub()
    extra = ["--batch"] if mode == "batch" else []
    mons = {
        m: node(
            "monitor",
            "--connect",
            hub.endpoint,
            "--group",
            "g",
            "--member",
            m,
            "--estimate-every",
            "10",
            "--checkpoint-every",
            "1",
            *extra,
        )
        for m in ("ma", "mb")
    }
    lst = Listener(hub.endpoint, "hoid/*/alert")
    est = Listener(hub.endpoint, "hoid/*/estimate")
    snd = None
    try:
        assert lst.wait(lambda: all(_member_alive(lst.session, m) for m in mons), 30)
        snd = sender(hub.endpoint, STATIONS)
        # every station watched by exactly one monitor
        assert est.wait(lambda: {k.split("/")[1] for _, k, _ in est.items} >= set(STATIONS), 30)
        time.sleep(2.5)  # every station checkpointed at least once
        owners = Ownership("ma", mons)
        victim = owners.owner(STATIONS[0])
        theirs = [s for s in STATIONS if owners.owner(s) == victim]
        t_kill = time.monotonic()
        mons[victim].send_signal(signal.SIGKILL)
        mons[victim].wait()

        def taken():
            got = {k.split("/")[1]: t for t, k, m in lst.items if m.get("kind") == "monitor_takeover"}
            return got if set(theirs) <= set(got) else None

        got = lst.wait(taken, 10)
        assert got, f"no takeover of {theirs}: {[m for _, _, m in lst.items]}"
        delays = [got[s] - t_kill for s in theirs]
        assert max(delays) < 2.0, delays
        texts = {k.split("/")[1]: m["text"] for _, k, m in lst.items if m.get("kind") == "monitor_takeover"}
        assert all("(it left): resumed from " in texts[s] for s in theirs), texts

        def first_after():  # each station's first estimate from the survivor after its takeover
            firsts: dict = {}
            for t, k, m in est.items:
                st = k.split("/")[1]
                if st in got and t > got[st]:
                    firsts.setdefault(st, (t - got[st], m["status"]))
            return firsts if set(theirs) <= set(firsts) else None

        firsts = est.wait(first_after, 10)
        assert firsts, "the survivor publishes no estimate of the stations it took over"
        # resumed, not restarted: usable from the first estimate on (a fresh RLS warms up)
        assert all(status == "OK" for _, status in firsts.values()), firsts
        survivor = next(m for m in mons if m != victim)
        st = status(est.session, theirs[0])
        assert st is not None and st["node"]["member"] == survivor and st["node"]["taken_over"] >= len(theirs)
        print(
            f"{mode}: {len(theirs)} stations taken over in "
            f"{min(delays) * 1e3:.0f}-{max(delays) * 1e3:.0f} ms, "
            f"first estimate {max(d for d, _ in firsts.values()) * 1e3:.0f} ms after at most"
        )
    finally:
        _teardown(snd, lst, est, mons, hub)


@pytest.mark.parametrize("mode", ["stream", "batch"])
def test_a_joining_monitor_gets_its_stations_with_their_state(mode):
    """A rebalance (a member joins the group) hands each moving station's state over: the member
    letting it go sends a final checkpoint, the one getting it holds its samples until that
    arrives and resumes from it, so the first estimate of the new owner is a usable one."""
    hub = Hub()
    extra = ["--batch"] if mode == "batch" else []

    def monitor(m):
        return node("monitor", "--connect", hub.endpoint, "--group", "g", "--member", m,
                    "--estimate-every", "10", *extra)  # fmt: skip

    mons = {"ma": monitor("ma")}
    lst = Listener(hub.endpoint, "hoid/*/alert")
    est = Listener(hub.endpoint, "hoid/*/estimate")
    snd = None
    try:
        assert lst.wait(lambda: _member_alive(lst.session, "ma"), 30)
        snd = sender(hub.endpoint, STATIONS)
        assert est.wait(lambda: {k.split("/")[1] for _, k, _ in est.items} >= set(STATIONS), 30)
        time.sleep(2.5)  # ma's estimators are past their warm-up
        t_join = time.monotonic()
        mons["mb"] = monitor("mb")
        moving = [s for s in STATIONS if Ownership("ma", mons).owner(s) == "mb"]
        assert moving

        def takeovers():
            got = {
                (k.split("/")[1], "ma" if " takes over " in m["text"] else "mb"): (t, m["text"])
                for t, k, m in lst.items
                if m.get("kind") == "monitor_takeover" and t > t_join
            }
            return got if all((s, "mb") in got and (s, "ma") in got for s in moving) else None

        got = lst.wait(takeovers, 30)
        if not got:
            said = {
                (k.split("/")[1], m["text"]) for t, k, m in lst.items if m.get("kind") == "monitor_takeover"
            }
            raise AssertionError(f"no full rebalance of {moving}: {sorted(said)}")
        for s in moving:
            assert got[(s, "ma")][1].endswith("(rebalanced): its state handed over"), got[(s, "ma")]
            assert "took over from ma (rebalanced): resumed from ma's checkpoint" in got[(s, "mb")][1], got

        def first_after():
            firsts = {}
            for t, k, m in est.items:
                st = k.split("/")[1]
                if st in moving and t > got[(st, "mb")][0]:
                    firsts.setdefault(st, m["status"])
            return firsts if set(moving) <= set(firsts) else None

        firsts = est.wait(first_after, 10)
        assert firsts and all(v == "OK" for v in firsts.values()), firsts
    finally:
        _teardown(snd, lst, est, mons, hub)


def _member_alive(session, name):
    return any(
        r.ok is not None for r in session.liveliness().get(f"hoid/_all/monitors/g/{name}", timeout=1.0)
    )


@pytest.mark.slow
def test_a_second_monitor_of_the_same_name_is_refused():
    hub = Hub()
    first = node("monitor", "--connect", hub.endpoint, "--group", "g", "--member", "twin")
    lst = Listener(hub.endpoint, "hoid/*/alert")
    try:
        assert lst.wait(lambda: _member_alive(lst.session, "twin"), 30)
        second = subprocess.run(
            [*NODE_CMD, "monitor", "--connect", hub.endpoint, "--group", "g", "--member", "twin"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert second.returncode != 0
        assert "already live in group 'g'" in second.stderr
        assert first.poll() is None  # the first one carries on
    finally:
        lst.close()
        stop(first)
        hub.stop()


def test_a_rebalance_of_the_batched_monitor_publishes_every_stations_queued_messages():
    """A membership change flushes the bank: the messages of every station's queued samples
    are published, those of the stations this monitor keeps as well as of those it lets go
    (it kept only the released stations' once, and the alerts of the others were lost)."""
    from hoid_fsim.bus.schema import encode, make
    from hoid_fsim.bus.session import open_session
    from hoid_fsim.monitoring.stream import monitor_factory
    from hoid_fsim.nodes.monitor import MonitorNode

    stations = [f"rb{k}" for k in range(12)]
    later = Ownership("m1", ["m1", "m2"])
    stay = {s for s in stations if later.owner(s) == "m1"}
    assert stay and stay != set(stations)  # some stay with m1, some move to m2
    hub = Hub()
    s = open_session("client", connect=[hub.endpoint])
    node = MonitorNode(
        s, monitor_factory(28, detectors=("CUSUM",), keep=False), batch=True, group="rbg", member="m1"
    )
    published: list = []
    node._publish = lambda st, items: published.append((st, list(items)))  # type: ignore[method-assign]
    try:
        for st in stations:
            for i in range(20):
                msg = encode(make("hoid.loop", i, "r1", None, t=i * 0.01, e=0.1 * (i % 3), u=0.01 * (i % 5)))
                node.handle("loop", f"hoid/{st}/loop", msg, float(i))
        assert published == []  # queued in the bank, not flushed yet
        node._members = {"m1", "m2"}
        node.handle("members", "", b"", 1.0)
        estimated = {st for st, items in published if any(t == "estimate" for t, _ in items)}
        assert estimated == set(stations)
        assert set(node.stations) == stay  # and the others were let go
    finally:
        node.close()
        s.close()
        hub.stop()


def test_a_station_joined_without_its_final_checkpoint_says_it_restarted():
    """A member joins and a station comes to it from a member still alive whose final checkpoint
    does not come within the grace (the old owner slow to see the join, or the checkpoint lost):
    the joiner takes the station over afresh after the grace, with every held sample, and its
    takeover alert says so."""
    from hoid_fsim.bus.schema import encode, make
    from hoid_fsim.bus.session import open_session
    from hoid_fsim.monitoring.stream import monitor_factory
    from hoid_fsim.nodes.monitor import MonitorNode

    own = Ownership("m2", ["m1", "m2"])
    name = next(s for s in (f"jn{k}" for k in range(50)) if own.owner(s) == "m2")
    hub = Hub()
    s = open_session("client", connect=[hub.endpoint])
    node = MonitorNode(s, monitor_factory(keep=False, detectors=("CUSUM",)), group="jn", member="m2")
    said: list = []
    node._publish = lambda st, items: said.extend(items)  # type: ignore[method-assign]
    node._members = {"m1", "m2"}
    node.handle("members", "", b"", 0.0)
    grace = node.handover.grace
    try:
        n = int(grace / 0.01) + 20
        for i in range(n):
            msg = encode(make("hoid.loop", i, "r1", t=i * 0.01, e=0.1 * (i % 3), u=0.01 * (i % 5)))
            node.handle("loop", f"hoid/{name}/loop", msg, i * 0.01)
            if i * 0.01 < grace - 0.01:
                assert name not in node.stations  # held for the final checkpoint
        texts = [f["text"] for t, f in said if f.get("kind") == "monitor_takeover"]
        why = f"estimator restarted (no checkpoint of it from m1 within {grace:g} s)"
        assert texts == [f"monitor m2 took over from m1 (rebalanced): {why}"], texts
        assert node.stations[name].last_seq == n - 1  # the held samples were replayed, none lost
    finally:
        node.close()
        s.close()
        hub.stop()


@pytest.mark.parametrize("relayed", [True, False])
def test_a_replay_after_a_takeover_does_not_raise_again_what_the_old_owner_said(relayed):
    """The heir replays the samples since the owner's checkpoint, and its detectors alarm again
    on a change the owner had alarmed on after that checkpoint: the heir keeps the owner's
    alerts of the station and drops the replay's repeats. (``relayed=False``: the heir did not
    hear those alerts, and the repeat is published; the filter is what removes it.)"""
    from busutil import gain_steps

    from hoid_fsim.bus.schema import encode, make
    from hoid_fsim.bus.session import open_session
    from hoid_fsim.monitoring.stream import monitor_factory
    from hoid_fsim.nodes.monitor import MonitorNode

    spec = monitor_factory(keep=False, detectors=("LOOP-W", "CUSUM"), estimate_every=10)
    e, u = gain_steps(4600, seed=2)  # the gain changes at sample 4000
    loop = lambda i: encode(make("hoid.loop", i, "r1", t=i * 0.01, e=float(e[i]), u=float(u[i])))  # noqa: E731
    loops = [loop(i) for i in range(4600)]
    own = Ownership("m1", ["m1", "m2"])
    name = next(s for s in (f"dd{k}" for k in range(50)) if own.owner(s) == "m1")
    hub = Hub()
    s = open_session("client", connect=[hub.endpoint])
    nodes = {m: MonitorNode(s, spec, group="dd", member=m) for m in ("m1", "m2")}
    said: dict = {m: [] for m in nodes}
    for m, nd in nodes.items():
        nd._publish = lambda st, items, m=m: said[m].extend(items)  # type: ignore[method-assign]
        nd._members = {"m1", "m2"}
        nd.handle("members", "", b"", 0.0)
    try:
        key = f"hoid/{name}/loop"
        for i in range(4400):
            now = i * 0.01
            if i == 3800:  # the owner's last checkpoint before the change
                st = nodes["m1"].stations[name]
                blob = nodes["m1"].handover.pack(name, st.run, st.last_seq, st.last_t, st.state(), now)
                nodes["m2"]._on_checkpoint(f"hoid/_all/monitors/dd/state/{name}", blob, now)
            n1 = len(said["m1"])
            for nd in nodes.values():
                nd.handle("loop", key, loops[i], now)
            for topic, fields in said["m1"][n1:]:
                if topic == "alert" and relayed:
                    alert = encode(make("hoid.alert", 0, "r1", **fields))
                    nodes["m2"]._on_alert(f"hoid/{name}/alert", alert, now)
        raised = [f["id"] for t, f in said["m1"] if t == "alert" and f.get("state") == "raised"]
        assert raised, "the owner did not alarm on the change"
        assert said["m2"] == []  # the heir said nothing while the owner lived
        nodes["m2"]._members = {"m2"}  # m1 dies
        nodes["m2"].handle("members", "", b"", 44.0)
        nodes["m2"].handle("loop", key, loops[4400], 44.0)
        texts = [f["text"] for t, f in said["m2"] if f.get("kind") == "monitor_takeover"]
        assert len(texts) == 1 and "resumed from m1's checkpoint at sample 3799" in texts[0], texts
        again = [f["id"] for t, f in said["m2"] if t == "alert" and f.get("state") == "raised"]
        if relayed:
            assert not set(again) & set(raised), again
        else:
            assert set(raised) <= set(again), (raised, again)
    finally:
        for nd in nodes.values():
            nd.close()
        s.close()
        hub.stop()


def test_a_member_joining_does_not_cost_the_heir_its_checkpoint():
    """m2 would inherit the station from m1 before and after m3 joins: the checkpoint it holds
    survives the membership change, and m1's death after it is still a resumed takeover."""
    from busutil import gain_steps

    from hoid_fsim.bus.schema import encode, make
    from hoid_fsim.bus.session import open_session
    from hoid_fsim.monitoring.stream import monitor_factory
    from hoid_fsim.nodes.monitor import MonitorNode

    three, two = Ownership("m1", ["m1", "m2", "m3"]), Ownership("m1", ["m1", "m2"])
    name = next(
        s for s in (f"hk{k}" for k in range(500))
        if three.owner(s) == two.owner(s) == "m1" and three.heir(s) == two.heir(s) == "m2"
    )  # fmt: skip
    spec = monitor_factory(keep=False, detectors=("CUSUM",), estimate_every=10)
    e, u = gain_steps(700, seed=3)
    loops = [encode(make("hoid.loop", i, "r1", t=i * 0.01, e=float(e[i]), u=float(u[i]))) for i in range(700)]
    hub = Hub()
    s = open_session("client", connect=[hub.endpoint])
    nodes = {m: MonitorNode(s, spec, group="hk", member=m) for m in ("m1", "m2")}
    said: list = []
    nodes["m2"]._publish = lambda st, items: said.extend(items)  # type: ignore[method-assign]
    nodes["m1"]._publish = lambda st, items: None  # type: ignore[method-assign]
    try:
        for nd in nodes.values():
            nd._members = {"m1", "m2"}
            nd.handle("members", "", b"", 0.0)
        for i in range(600):
            for nd in nodes.values():
                nd.handle("loop", f"hoid/{name}/loop", loops[i], i * 0.01)
        st = nodes["m1"].stations[name]
        blob = nodes["m1"].handover.pack(name, st.run, st.last_seq, st.last_t, st.state(), 6.0)
        nodes["m2"]._on_checkpoint(f"hoid/_all/monitors/hk/state/{name}", blob, 6.0)
        nodes["m2"]._members = {"m1", "m2", "m3"}  # m3 joins
        nodes["m2"].handle("members", "", b"", 6.1)
        assert name in nodes["m2"].handover.kept
        nodes["m2"]._members = {"m2", "m3"}  # m1 dies
        nodes["m2"].handle("members", "", b"", 6.2)
        for i in range(600, 700):
            nodes["m2"].handle("loop", f"hoid/{name}/loop", loops[i], i * 0.01)
        texts = [f["text"] for t, f in said if f.get("kind") == "monitor_takeover"]
        assert texts and "resumed from m1's checkpoint at sample 599" in texts[0], texts
    finally:
        for nd in nodes.values():
            nd.close()
        s.close()
        hub.stop()
