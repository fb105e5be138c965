"""Benchmark of monitor takeover across hosts (prints figures; not a test; needs root).

    python benchmarks/bench_takeover.py [--kills 20] [--change-after 3,0.5] [--checkpoint-every 5]

Three network namespaces of our own on a veth bridge, a zenoh router on each (the set-up of
``tests/test_multihost.py``): sims on hosts 1 and 2 (8 stations at 100 Hz, each a gain-step
stream whose gain changes every 40 s, the stations staggered by 0.97 s), a batched monitor of
group ``g`` on each, a MAVLink bridge and a listener on host 3.

Each round SIGKILLs one monitor (the two in turn), timed so that one of its stations (each in
turn) changes its gain ``--change-after`` s later; 12 s after that change the killed monitor is
restarted and gets its stations back (a rebalance). The figures:

- every station of the victim, from the kill to its ``monitor_takeover`` alert at host 3, and
  from that alert to the new owner's first usable (OK) estimate; how many takeovers resumed
  from a checkpoint;
- LOOP-W's alarm delay (its ``t_alarm`` less the change's time, both on the sample clock) of
  every gain change of every station, by what happened to its station shortly before: nothing
  (the reference), the kill of its monitor (the aimed changes, and the others of the victim's
  stations that fell within 15 s of the kill), or the restart's rebalance; a change counts as
  found when LOOP-W alarms within 15 s of it, and as alarmed twice when a second alarm follows
  within 15 s.

``--checkpoint-every 0`` runs the same rounds without checkpoints (every takeover and every
rebalance starts the station afresh): the control that shows what the handover is worth.
At the end host 1's cable is cut for 3 s and restored.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))

WINDOW = 15.0  # [s] a change is found when LOOP-W alarms within this long after it
NEAR = 15.0  # [s] a change this soon after a kill or a restart of its monitor is 'disturbed'


def changes_and_alarms(r: dict):
    """Per change of every station: (station, its wall time, its sample, LOOP-W's alarms within
    WINDOW after it as (delay, latency of the alert at host 3))."""
    from test_multihost import CHANGE_EVERY, RECORD, STAGGER, sample_clock

    class _W:  # sample_clock reads a Watch's since()
        def __init__(self, lines):
            self.lines = lines

        def since(self, t0):
            return self.lines

    lines = r["lines"]
    alarms: dict[str, list[float]] = {}
    seen: dict[str, tuple[float, float]] = {}
    for m in lines:
        key = m.get("key")
        if not key:
            continue
        st = key.split("/")[1]
        if m.get("sample") is not None:
            a, b = seen.get(st, (m["t"], m["t"]))
            seen[st] = (min(a, m["t"]), max(b, m["t"]))
        raised = m.get("state") in (None, "raised")
        if m.get("kind") == "adaptation" and m.get("detector") == "LOOP-W" and raised:
            alarms.setdefault(st, []).append((m["t_alarm"], m["t"]))
    out = []
    for names in r["stations"].values():
        t0 = sample_clock(_W(lines), names)
        if t0 is None:
            continue
        for k, st in enumerate(names):
            if st not in seen:
                continue
            first, last = seen[st]
            i_lo = int((first + 20.0 - t0) / 0.01)  # past the start-up warm-up
            i_hi = int((last - WINDOW - t0) / 0.01)
            for i in range(i_lo, i_hi + 1):
                j = i + STAGGER * k
                if j % CHANGE_EVERY or j % RECORD == 0:
                    continue
                tc = 0.01 * i
                # (delay on the sample clock, the alert's arrival at host 3 after its sample's time)
                after = sorted((a - tc, rx - t0 - a) for a, rx in alarms.get(st, ()) if 0 < a - tc <= WINDOW)
                out.append((st, t0 + tc, i, after))
    return out


def classify(r: dict, changes):
    """Each change's bucket: what its station's monitors did shortly before it."""
    from test_multihost import MEMBERS

    from hoid_fsim.monitoring.station import Ownership

    own = Ownership(MEMBERS[0], MEMBERS)
    targets = {(rd["target"], rd["change"]): rd["after"] for rd in r["rounds"] if "target" in rd}
    rows = []
    for st, tw, i, after in changes:
        owner = own.owner(st)
        events = []
        for rd in r["rounds"]:
            if rd["victim"] != owner:
                continue
            events += [(tw - rd["t_kill"], "kill"), (tw - rd["t_back"], "rebalance")]
        near = [(dt, what) for dt, what in events if -WINDOW <= dt <= NEAR]
        if (st, i) in targets:
            bucket = f"{targets[(st, i)]:g} s after a kill (aimed)"
        elif not near:
            bucket = "undisturbed"
        else:
            dt, what = min(near, key=lambda x: abs(x[0]))
            bucket = f"0-{NEAR:g} s after a {what}" if dt >= 0 else f"a {what} in the {WINDOW:g} s after"
        rows.append((bucket, after))
    return rows


def table(rows):
    order = sorted({b for b, _ in rows}, key=lambda b: (b != "undisturbed", b))
    print(f"{'LOOP-W alarm delay [s], change':<36} {'n':>4} {'found':>7} {'median':>7} {'p90':>6} {'max':>6} "
          f"{'twice':>6}  alert at host 3 after its sample: median / max [ms]")  # fmt: skip
    for b in order:
        ds = [a for bb, a in rows if bb == b]
        found = [a[0][0] for a in ds if a]
        late = np.array([a[0][1] for a in ds if a]) * 1e3
        twice = sum(1 for a in ds if len(a) > 1)
        f = np.array(found)
        stats = f"{'-':>7} {'-':>6} {'-':>6}"
        if f.size:
            stats = f"{np.median(f):7.2f} {np.percentile(f, 90):6.2f} {f.max():6.2f}"
            stats += f" {twice:>6}  {np.median(late):.0f} / {late.max():.0f}"
        print(f"{b:<36} {len(ds):>4} {len(found):>3}/{len(ds):<3} {stats}")


def checkpoint_size() -> None:
    """The size of one station's checkpoint after 60 s of a gain-step stream, the batched
    monitor's default detectors (what each owner sends every --checkpoint-every s)."""
    import time

    from busutil import gain_steps

    from hoid_fsim.bus.schema import encode, make
    from hoid_fsim.detect.names import BUS_NAMES
    from hoid_fsim.monitoring import checkpoint as ck
    from hoid_fsim.monitoring.station import StationBank
    from hoid_fsim.monitoring.stream import monitor_factory

    spec = monitor_factory(keep=False, detectors=BUS_NAMES, estimate_every=10)
    e, u = gain_steps(6000, seed=2)
    bank = StationBank(spec)
    for i in range(6000):
        bank.feed("s1", encode(make("hoid.loop", i, "r", t=i * 0.01, e=float(e[i]), u=float(u[i]))), 0.0)
        if i % 10 == 9:
            bank.flush()
    st = bank.stations["s1"]
    head = dict(kind="bank", spec=ck.spec_id(spec), station="s1", run=st.run, seq=st.last_seq, t=st.last_t,
                member="m1", stamp=0.0)  # fmt: skip
    blob = ck.pack(head, bank.state("s1"))  # the first also hashes the build's source
    t = time.perf_counter()
    for _ in range(20):
        blob = ck.pack(head, bank.state("s1"))
    dt = (time.perf_counter() - t) / 20
    print(
        f"one station's checkpoint ({','.join(BUS_NAMES)}): {len(blob) / 1e3:.0f} kB, packed in "
        f"{dt * 1e3:.2f} ms; every 5 s: {len(blob) / 5e3:.0f} kB/s per station, "
        f"{len(blob) / 5e3:.0f} MB/s and {dt * 200:.2f} monitor cores for 1000"
    )


def main():
    from netns import netns_unavailable
    from test_multihost import run_hosts

    ap = argparse.ArgumentParser()
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--change-after", default="3,0.5", help="[s] from a kill to the aimed change, in turn")
    ap.add_argument("--checkpoint-every", type=float, default=None, help="the monitors' (default: 5 s)")
    ap.add_argument("--save", type=Path, help="write what host 3 saw and the rounds here (JSON)")
    ap.add_argument("--size-only", action="store_true", help="only the checkpoint's size (no root needed)")
    a = ap.parse_args()
    checkpoint_size()
    if a.size_only:
        return
    why = netns_unavailable()
    if why:
        sys.exit(f"bench_takeover: {why}")
    offsets = [float(x) for x in a.change_after.split(",") if x.strip()]
    extra = () if a.checkpoint_every is None else ("--checkpoint-every", f"{a.checkpoint_every:g}")
    with tempfile.TemporaryDirectory() as tmp:
        r = run_hosts(Path(tmp), a.kills, change_after=offsets, extra=extra)
    if a.save:
        a.save.write_text(json.dumps({k: r[k] for k in ("lines", "rounds", "stations")}))
    d = np.array(r["delays"]) * 1e3
    w = np.array(r["warmups"]) * 1e3
    ck = "monitor default (5 s)" if a.checkpoint_every is None else f"{a.checkpoint_every:g} s"
    print(f"{a.kills} kills, {d.size} station takeovers (4 stations per monitor); checkpoints every {ck}")
    print(
        f"kill -> monitor_takeover alert at host 3: min {d.min():.0f}  median {np.median(d):.0f}  "
        f"p95 {np.percentile(d, 95):.0f}  max {d.max():.0f} ms"
    )
    if w.size:
        print(
            f"takeover -> first usable (OK) estimate: min {w.min():.0f}  median {np.median(w):.0f}  "
            f"max {w.max():.0f} ms ({w.size} of {d.size} seen)"
        )
    texts = [m.get("text") or "" for m in r["lines"] if m.get("kind") == "monitor_takeover"]
    left = [t for t in texts if "(it left)" in t]
    joined = [t for t in texts if " took over from " in t and "(rebalanced)" in t]
    res = lambda ts: sum("resumed from" in t for t in ts)  # noqa: E731
    print(
        f"takeovers of a killed monitor's stations resumed from a checkpoint: {res(left)} of {len(left)}; "
        f"rebalances to the restarted monitor resumed: {res(joined)} of {len(joined)}"
    )
    table(classify(r, changes_and_alarms(r)))
    lost, back, moved = r["cut"]
    print(
        f"cable cut 3 s: stream_lost for {sorted(lost)}, stream_resumed for {sorted(back)}; "
        f"stations moved to another monitor: {moved}"
    )
    print(f"processes that died on their own: {r['dead'] or 'none'}")


if __name__ == "__main__":
    main()
