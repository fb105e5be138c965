"""Several hosts on zenoh's router mesh (#20): three network namespaces of our own on a veth
bridge, a router on each; sims on hosts 1 and 2, a monitor of group ``g`` on each of them, a
MAVLink bridge and a ground-station listener on host 3.

- Kill a monitor (SIGKILL): every station it watched is watched again by the other within 2 s
  (its monitor_takeover alert reaches host 3, and so does the STATUSTEXT of the bridge's
  station); restart it and it takes its stations back. Repeated ``KILLS`` times.
- Cut host 1's cable and restore it: nothing crashes; for each station whose samples cross
  that cable, host 3 hears stream_lost and then stream_resumed, or, when the cut closed the
  routers' link so that the monitors lost sight of each other, the monitor_takeover of the
  monitor on host 1; every station is watched again afterwards.

``benchmarks/bench_takeover.py`` runs the same hosts for more kills and prints the figures.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import pytest
from busutil import SENDER, wait_for
from netns import NODE, Hosts, netns_unavailable

from hoid_fsim.monitoring.station import Ownership

pytestmark = [pytest.mark.bus, pytest.mark.slow]

WHY = netns_unavailable()
HERE = os.path.dirname(os.path.abspath(__file__))
MEMBERS = ("m1", "m2")

# host 3's listener: every alert and estimate arriving at its router, and every STATUSTEXT the
# bridge sends to 127.0.0.1:14550 there, as JSON lines on stdout
WATCHER = r"""
import json, os, sys, threading, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from hoid_fsim.bus.session import open_session
out = threading.Lock()
def say(**kw):
    with out:
        print(json.dumps({"t": time.time(), **kw}), flush=True)
def on(sample):
    m = json.loads(sample.payload.to_bytes())
    k = str(sample.key_expr)
    say(key=k, kind=m.get("kind"), text=m.get("text"), sample=m.get("sample"), status=m.get("status"),
        detector=m.get("detector"), t_alarm=m.get("t_alarm"), state=m.get("state"))
s = open_session("client", connect=[sys.argv[1]])
subs = [s.declare_subscriber("hoid/*/alert", on), s.declare_subscriber("hoid/*/estimate", on)]
def member(sample):
    say(member=str(sample.key_expr).rsplit("/", 1)[-1], alive=str(sample.kind) == "SampleKind.PUT")
subs.append(s.liveliness().declare_subscriber("hoid/_all/monitors/g/*", member, history=True))
gcs = mavutil.mavlink_connection("udpin:127.0.0.1:14550")
say(ready=True)
beat = False
while True:
    m = gcs.recv_match(type=["STATUSTEXT", "HEARTBEAT"], blocking=True, timeout=0.5)
    if m is not None and m.get_type() == "STATUSTEXT":
        say(mavlink=m.text)
    elif m is not None and not beat:
        beat = True
        say(heartbeat=True)
"""


def pick_stations():
    """Two stations per host for each monitor to own (so that each kill and the cable cut
    move stations both ways), by name, deterministically."""
    own = Ownership(MEMBERS[0], MEMBERS)
    chosen: dict[tuple[int, str], list[str]] = {(h, m): [] for h in (1, 2) for m in MEMBERS}
    k = 0
    while any(len(v) < 2 for v in chosen.values()):
        for h in (1, 2):
            name = f"h{h}s{k}"
            key = (h, own.owner(name))
            if len(chosen[key]) < 2:
                chosen[key].append(name)
        k += 1
    return {h: [s for m in MEMBERS for s in chosen[(h, m)]] for h in (1, 2)}, own


class Watch:
    """Host 3's JSON lines, read in a thread."""

    def __init__(self, proc):
        self.lines: list[dict] = []
        self.lock = threading.Lock()
        self.proc = proc
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            try:
                m = json.loads(line)
            except ValueError:
                continue
            with self.lock:
                self.lines.append(m)

    def since(self, t0: float) -> list[dict]:
        with self.lock:
            return [m for m in self.lines if m["t"] >= t0]

    def wait(self, pred, timeout: float):
        return wait_for(pred, timeout)


def start_monitor(hosts, m, extra=()):
    i = MEMBERS.index(m)
    return hosts.run(i, *NODE, "monitor", "--connect", hosts.endpoint(i), "--group", "g", "--member", m,
                     "--batch", "--estimate-every", "10", *extra)  # fmt: skip


#: the SENDER's gain changes: station k of a host's list at the samples i where
#: (i + 97 k) % 4000 == 0, but not where its 600 s record wraps ((i + 97 k) % 60000 == 0)
CHANGE_EVERY, STAGGER, RECORD = 4000, 97, 60000


def sample_clock(watch, names) -> float | None:
    """The wall time of sample 0 of the SENDER of stations ``names`` (the namespaces share the
    wall clock): the earliest arrival of an estimate, less its sample's time."""
    ts = [m["t"] - 0.01 * m["sample"] for m in watch.since(0)
          if m.get("sample") is not None and m.get("key", "").split("/")[1] in names]  # fmt: skip
    return min(ts) if ts else None


def next_change(t0: float, k: int, after: float) -> int:
    """The first sample of a gain change of station ``k`` whose wall time is after ``after``."""
    i = CHANGE_EVERY * (int((after - t0) / 0.01 + STAGGER * k) // CHANGE_EVERY + 1) - STAGGER * k
    while (i + STAGGER * k) % RECORD == 0 or t0 + 0.01 * i <= after:
        i += CHANGE_EVERY
    return i


def takeover_round(hosts, watch, mons, victim, owned, killed, warmups, bridge_station=None, aim=None,
                   extra=()):  # fmt: skip
    """Kill ``victim``; the seconds from the kill to each of its stations' monitor_takeover
    alert at host 3; then restart it and wait until it has its stations back. ``aim``: (the
    wall time to kill at, the wall time to restart after), default now and at once."""
    if aim is not None:
        time.sleep(max(0.0, aim[0] - time.time()))
    t_kill = time.time()
    mons[victim].kill()
    mons[victim].wait()
    killed.append(mons[victim])

    def taken():
        got = {}
        for m in watch.since(t_kill):
            if m.get("kind") == "monitor_takeover" and "(it left)" in (m.get("text") or ""):
                got.setdefault(m["key"].split("/")[1], m["t"] - t_kill)
        return got if set(owned) <= set(got) else None

    got = watch.wait(taken, 10)
    assert got, f"{victim}'s stations {owned} not taken over: {watch.since(t_kill)[-5:]}"

    def usable():  # the new monitor's first usable estimate of each station (its warm-up)
        ok = {}
        for m in watch.since(t_kill):
            st = m.get("key", "").split("/")[1] if m.get("key") else None
            if st in got and m.get("status") == "OK" and m["t"] - t_kill > got[st]:
                ok.setdefault(st, m["t"] - t_kill - got[st])
        return ok if set(owned) <= set(ok) else None

    warm = watch.wait(usable, 10) or {}
    warmups.extend(warm.values())
    if bridge_station is not None:
        assert watch.wait(
            lambda: "took over" in "".join(m.get("mavlink") or "" for m in watch.since(t_kill)),
            5,
        ), "the takeover alert did not reach the ground station on host 3"
    if aim is not None:
        time.sleep(max(0.0, aim[1] - time.time()))
    t_back = time.time()
    mons[victim] = start_monitor(hosts, victim, extra)

    def watched_again():
        # the old owner's monitor_takeover alert says it let the station go; an estimate after
        # it (by more than the old owner's last messages in flight) says the restarted monitor
        # watches it (a restarted monitor says nothing when it starts a station it never knew of)
        released: dict[str, float] = {}
        again = set()
        for m in watch.since(t_back):
            st = m["key"].split("/")[1] if m.get("key") else None
            if m.get("kind") == "monitor_takeover":
                released.setdefault(st, m["t"])
            elif st in released and m.get("sample") is not None and m["t"] > released[st] + 0.2:
                again.add(st)
        return again >= set(owned)

    assert watch.wait(watched_again, 30), (
        f"{victim} did not take its stations back: {watch.since(t_back)[-5:]}"
    )
    return [got[s] for s in owned], dict(t_kill=t_kill, victim=victim, taken=got, t_back=t_back)


def run_hosts(tmp_path, kills: int, cut: bool = True, change_after=(), extra=()):
    """The hosts, ``kills`` rounds and the cable cut. ``change_after``: seconds; each kill is
    timed so that one of the victim's stations (each in turn) changes its gain that many seconds
    later (the values in turn), and the victim is restarted 12 s after that change; ``extra``:
    the monitors' further arguments. Returns the figures (``delays``, ``warmups``, ``cut``,
    ``dead``) and what was seen (``lines``, ``rounds``, ``stations``)."""
    hosts = Hosts(3, tmp_path)
    try:
        hosts.start_routers()
        stations, own = pick_stations()
        watch = Watch(hosts.run(2, sys.executable, "-c", WATCHER, hosts.endpoint(2), stdout=subprocess.PIPE))
        assert watch.wait(lambda: any(m.get("ready") for m in watch.lines), 30), (
            "host 3's listener did not start"
        )
        mons = {m: start_monitor(hosts, m, extra) for m in MEMBERS}

        def members():
            alive: dict[str, bool] = {}
            for m in watch.since(0):
                if "member" in m:
                    alive[m["member"]] = m["alive"]
            return all(alive.get(m) for m in MEMBERS)

        # both monitors up (each knows the other: the later one asked at its start, the earlier
        # one heard the later one's token) before the first sample, so that every station goes
        # to its owner from the start
        assert watch.wait(members, 60), f"the monitors did not start: {watch.lines[-5:]}"
        time.sleep(1.0)
        for h in (1, 2):
            hosts.run(
                h - 1,
                sys.executable,
                "-c",
                SENDER,
                hosts.endpoint(h - 1),
                ",".join(stations[h]),
                HERE,
                "DROP",
            )
        bridge_station = next(s for s in stations[1] if own.owner(s) == "m1")
        hosts.run(2, *NODE, "bridge", "--connect", hosts.endpoint(2), "--station", bridge_station)
        assert watch.wait(lambda: any(m.get("heartbeat") for m in watch.lines), 30), (
            "no MAVLink from the bridge"
        )
        everyone = stations[1] + stations[2]
        # every station watched, each by its owner, seen from host 3
        assert watch.wait(
            lambda: (
                {m["key"].split("/")[1] for m in watch.lines if m.get("sample") is not None} >= set(everyone)
            ),
            60,
        ), "not every station is watched"
        delays: list[float] = []
        warmups: list[float] = []
        killed: list = []
        rounds: list[dict] = []
        for n in range(kills):
            victim = MEMBERS[n % 2]
            owned = [s for s in everyone if own.owner(s) == victim]
            aim = None
            if change_after:
                target = owned[(n // 2) % len(owned)]
                after = change_after[(n // 2) % len(change_after)]
                h = 1 if target in stations[1] else 2
                t0 = sample_clock(watch, stations[h])
                assert t0 is not None
                i = next_change(t0, stations[h].index(target), time.time() + after + 1.0)
                t_change = t0 + 0.01 * i
                aim = (t_change - after, t_change + 12.0)
            via = bridge_station if victim == "m1" else None
            d, info = takeover_round(hosts, watch, mons, victim, owned, killed, warmups, via, aim, extra)
            delays += d
            if aim is not None:
                info.update(target=target, change=i, after=after)
            rounds.append(info)
        lost_resumed = None
        if cut:
            # host 1's cable: its stations owned by m2 (on host 2) lose their samples there
            crossing = [s for s in stations[1] if own.owner(s) == "m2"]
            t_cut = time.time()
            hosts.link(0, up=False)
            time.sleep(3.0)
            hosts.link(0, up=True)

            def both():
                ms = watch.since(t_cut)
                of = lambda kind: {m["key"].split("/")[1] for m in ms if m.get("kind") == kind}  # noqa: E731
                lost, back, taken = of("stream_lost"), of("stream_resumed"), of("monitor_takeover")
                ok = all((s in lost and s in back) or s in taken for s in crossing)
                return (lost, back) if ok else None

            lost_resumed = watch.wait(both, 30)

            def evidence():  # what host 3 saw of the crossing stations and the members since the cut
                ms = watch.since(t_cut)
                alerts = [m for m in ms if m.get("kind") and m["key"].split("/")[1] in crossing]
                members = [m for m in ms if "member" in m]
                last = {}
                for m in ms:
                    if m.get("sample") is not None:
                        last[m["key"].split("/")[1]] = m["sample"]
                return f"alerts {alerts}; members {members}; last samples {last}"

            assert lost_resumed, f"neither stream_lost / resumed nor a takeover for {crossing}: {evidence()}"
            moved = [m for m in watch.since(t_cut) if m.get("kind") == "monitor_takeover"]
            lost_resumed = (*lost_resumed, len(moved))
            # and every station is watched again afterwards
            t_after = time.time()
            assert watch.wait(
                lambda: (
                    {m["key"].split("/")[1] for m in watch.since(t_after) if m.get("sample") is not None}
                    >= set(everyone)
                ),
                30,
            ), "not every station is watched after the cable came back"
        dead = [p.args[3:6] for p in hosts.procs if p.poll() is not None and p not in killed]
        return dict(delays=delays, warmups=warmups, cut=lost_resumed, dead=dead, lines=watch.since(0),
                    rounds=rounds, stations=stations)  # fmt: skip
    finally:
        hosts.close()


@pytest.mark.skipif(WHY is not None, reason=f"no network namespaces: {WHY}")
def test_three_hosts_monitor_takeover_and_a_cut_cable(tmp_path):
    kills = int(os.environ.get("HOID_NETNS_KILLS", "6"))
    r = run_hosts(tmp_path, kills)
    delays, dead = r["delays"], r["dead"]
    assert not dead, f"processes that exited: {dead}"
    assert len(delays) >= kills and max(delays) < 2.0, delays
    print(f"{kills} kills: takeover {min(delays) * 1e3:.0f} / {sorted(delays)[len(delays) // 2] * 1e3:.0f} / "
          f"{max(delays) * 1e3:.0f} ms (min / median / max)")  # fmt: skip
