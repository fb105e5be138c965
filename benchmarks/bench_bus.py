"""Benchmark of the bus monitor (prints figures; not a test).

    python benchmarks/bench_bus.py [--stations 50,100,200,300] [--seconds 10] [--estimate-every 1]
                                   [--detect CUSUM,MA-Kedot] [--modes per-sample,batch]
                                   [--per-message 1,10] [--drain 0.1] [--segments 5]

``--modes``: the monitor per sample (today's default) and / or ``--batch`` (every station's
pending samples in one compiled call per tick); ``--per-message``: samples per loop message
(1: ``hoid.loop``, one message per sample; k > 1: ``hoid.loops`` with k samples, sent every k
ticks). Every combination runs, each mode with each station count, in this one run.

Real processes on 127.0.0.1: a hub, one ``hoid-fsim monitor``, and a load generator publishing
N stations' ``hoid/bK/loop`` at 100 Hz each (real e, u from a simulated TV12F run, so the
estimator and detectors do their normal work). For each N it reports

- the sample -> estimate latency of station b0 over the bus (p50 / p99, of the samples due
  after the first 2 s, when every station has joined; the p99 with the start too): from the moment the
  generator was due to publish the message carrying a sample (its schedule, so a late
  generator counts against us; with k samples per message, the last one's tick, so the k - 1
  ticks a sample waits in the sender are not counted) to the moment this process receives the
  monitor's estimate of that sample;
- whether the monitor kept up: every sample of every station estimated by the end, with the
  final backlog (the last estimate, from when its message was due), and the monitor process's CPU use (cores);
- the in-process cost of the same work (``StationMonitor.on_loop`` on the same payloads) in
  the same run, and the station count that cost alone would allow on one core.

The machine has 2 cores shared by the hub, the generator and the monitor.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))


def signals(n=8000):
    from hoid_fsim.pilot.population import population
    from hoid_fsim.sim.loop import RunSpec, simulate
    from hoid_fsim.task.scenario import load_scenario

    lr = simulate([RunSpec(load_scenario("tv12f-t5"), population(0)[0], seed=1)], engine="native")
    return lr["e"][0, :n], lr["u"][0, :n]


def payload(seq, e, u, run="bench", stamp=0.0):
    return (
        f'{{"schema":"hoid.loop","version":1,"seq":{seq},"stamp":{stamp!r},"run":"{run}",'
        f'"t":{seq * 0.01!r},"e":{e!r},"u":{u!r}}}'
    ).encode()


def payloads(i, k, e, u, run="bench"):
    """A ``hoid.loops`` message of samples i .. i+k-1 (e, u: those samples)."""
    seqs = list(range(i, i + k))
    return (
        f'{{"schema":"hoid.loops","version":1,"seq":{i // k},"stamp":0.0,"run":"{run}",'
        f'"seqs":{json.dumps(seqs)},"t":{json.dumps([q * 0.01 for q in seqs])},'
        f'"e":{json.dumps([float(x) for x in e])},"u":{json.dumps([float(x) for x in u])}}}'
    ).encode()


def generator(endpoint, n_stations, seconds, per_message=1):
    """Child process: N stations at 100 Hz, ``per_message`` samples per message; prints its start
    time and what it sent."""
    import zenoh

    from hoid_fsim.bus.session import open_session

    e, u = signals()
    k_m = per_message
    topic = "loop" if k_m == 1 else "loops"
    s = open_session("client", connect=[endpoint])
    pubs = [
        s.declare_publisher(f"hoid/b{k}/{topic}", congestion_control=zenoh.CongestionControl.BLOCK)
        for k in range(n_stations)
    ]
    n = int(seconds * 100) // k_m * k_m
    # every message made before the clock starts (the generator's own cost stays small)
    msgs = []
    for i in range(0, n, k_m):
        row = []
        for k in range(n_stations):
            idx = [(q % e.size + 37 * k) % e.size for q in range(i, i + k_m)]
            if k_m == 1:
                row.append(payload(i, float(e[idx[0]]), float(u[idx[0]])))
            else:
                row.append(payloads(i, k_m, e[idx], u[idx]))
        msgs.append(row)
    time.sleep(1.0)
    t0 = time.time() + 0.2
    print(json.dumps({"t0": t0}), flush=True)
    late = 0
    for m, row in enumerate(msgs):
        due = t0 + (m * k_m + k_m - 1) * 0.01  # when the message's last sample is there
        left = due - time.time()
        if left > 0:
            time.sleep(left)
        elif left < -0.01:
            late += 1
        for p, body in zip(pubs, row):
            p.put(body)
    print(json.dumps({"sent": n, "late_ticks": late * k_m}), flush=True)
    time.sleep(0.5)
    s.close()


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def in_process_cost(n=8000, estimate_every=1, names=("CUSUM", "MA-Kedot")):
    from hoid_fsim.monitoring.station import StationMonitor
    from hoid_fsim.monitoring.stream import monitor_factory

    e, u = signals(n)
    msgs = [payload(i, float(e[i]), float(u[i])) for i in range(n)]
    factory = monitor_factory(28, detectors=names, keep=False)

    st = StationMonitor("x", factory, estimate_every=estimate_every)
    for m in msgs[:200]:  # JIT
        st.on_loop(m, 0.0)
    st = StationMonitor("x", factory, estimate_every=estimate_every)
    t = time.perf_counter()
    for m in msgs:
        st.on_loop(m, 0.0)
    per = (time.perf_counter() - t) / n
    m = factory(0.0)
    t = time.perf_counter()
    for i in range(n):
        m.update(float(e[i]), float(u[i]))
    per_monitor = (time.perf_counter() - t) / n
    return per, per_monitor


def batched_cost(n_st=100, n=2000, k_m=10, estimate_every=1, names=("CUSUM", "MA-Kedot")):
    """In-process cost per sample of the batched path (StationBank.feed + flush), ``n_st``
    stations, ``k_m`` samples per message, one flush per tick of ``k_m`` samples."""
    from hoid_fsim.monitoring.station import StationBank
    from hoid_fsim.monitoring.stream import monitor_factory

    e, u = signals(n)
    factory = monitor_factory(28, detectors=names, keep=False)
    msgs = [
        payloads(i, k_m, e[i : i + k_m], u[i : i + k_m]) if k_m > 1 else payload(i, float(e[i]), float(u[i]))
        for i in range(0, n, k_m)
    ]
    bank = StationBank(factory, estimate_every=estimate_every)
    bank.warm_up()
    for k in range(n_st):
        bank.station(f"b{k}")
    t = time.perf_counter()
    for m in msgs:
        for k in range(n_st):
            bank.feed(f"b{k}", m, 0.0)
        bank.flush()
    return (time.perf_counter() - t) / (n * n_st)


def main():
    from busutil import Hub, node, status, stop

    from hoid_fsim.bus.session import open_session
    from hoid_fsim.detect.names import BUS_DETECT, parse_names

    ap = argparse.ArgumentParser()
    ap.add_argument("--stations", default="50,100,200,300")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--estimate-every", type=int, default=1)
    ap.add_argument("--detect", default=BUS_DETECT, help=f"the monitor's detectors (default {BUS_DETECT})")
    ap.add_argument(
        "--pin", action="store_true", help="monitor alone on CPU 1; hub, generator and this process on CPU 0"
    )
    ap.add_argument("--modes", default="per-sample,batch", help="monitor modes to compare")
    ap.add_argument("--drain", type=float, default=0.1, help="batch: the monitor's --drain ceiling [s]")
    ap.add_argument("--per-message", default="1,10", help="samples per loop message (1: hoid.loop)")
    ap.add_argument(
        "--segments", type=float, default=0.0, metavar="S", help="also print the latency per S s of the run"
    )
    ap.add_argument("--role", default="main")
    ap.add_argument("--endpoint")
    ap.add_argument("--n", type=int)
    a = ap.parse_args()
    if a.role == "generator":
        return generator(a.endpoint, a.n, a.seconds, int(a.per_message))

    if a.pin:
        os.sched_setaffinity(0, {0})  # children inherit: the hub and the generator
    names = parse_names(a.detect)
    per, per_monitor = in_process_cost(estimate_every=a.estimate_every, names=names)
    print(
        f"in-process: StationMonitor.on_loop {per * 1e6:.1f} us/sample (decode, sequencing, "
        f"estimator, {' + '.join(names)}, estimate message), Monitor.update alone "
        f"{per_monitor * 1e6:.1f} us -> {1 / (per * 100):.0f} stations at 100 Hz per core"
    )
    ks = [int(x) for x in a.per_message.split(",")]
    for k_m in ks:
        b = batched_cost(k_m=k_m, estimate_every=a.estimate_every, names=names)
        print(
            f"in-process: StationBank (100 stations, {k_m} sample(s) per message, a flush per "
            f"{k_m} tick(s)) {b * 1e6:.1f} us/sample -> {1 / (b * 100):.0f} stations at 100 Hz "
            f"per core ({per / b:.1f}x the per-sample path)"
        )
    rows = []
    combos = [(m, k) for m in a.modes.split(",") for k in ks if not (m == "per-sample" and k > 1)]
    for (mode, k_m), n_st in [(c, int(x)) for c in combos for x in a.stations.split(",")]:
        hub = Hub()
        args = [
            "monitor",
            "--connect",
            hub.endpoint,
            "--estimate-every",
            str(a.estimate_every),
            "--detect",
            ",".join(names),
            *(["--batch", "--drain", str(a.drain)] if mode == "batch" else []),
            "--max-stations",
            str(max(1024, n_st)),
        ]
        if a.pin:  # every thread of the monitor on CPU 1 from its start
            mon = subprocess.Popen(
                ["taskset", "-c", "1", sys.executable, "-P", "-m", "hoid_fsim.cli", *args],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        else:
            mon = node(*args)
        s = open_session("client", connect=[hub.endpoint])
        lat, lock = {}, threading.Lock()

        def on_est(sample):
            m = json.loads(sample.payload.to_bytes())
            with lock:
                lat[m["sample"]] = time.time()

        sub = s.declare_subscriber("hoid/b0/estimate", on_est)
        # the monitor is ready when its token is alive
        end = time.monotonic() + 30
        while time.monotonic() < end and not list(
            r for r in s.liveliness().get("hoid/*/node/monitor", timeout=0.5) if r.ok
        ):
            time.sleep(0.1)
        gen = subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--role",
                "generator",
                "--endpoint",
                hub.endpoint,
                "--n",
                str(n_st),
                "--seconds",
                str(a.seconds),
                "--per-message",
                str(k_m),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        t0 = json.loads(gen.stdout.readline())["t0"]
        c0 = cpu_seconds(mon.pid)
        w0 = time.monotonic()
        sent = json.loads(gen.stdout.readline())
        gen.wait()
        n = sent["sent"]
        # let the monitor finish what it has; how long after the last sample was due it is done
        end = time.monotonic() + 60
        caught = False
        while time.monotonic() < end:
            sts = [status(s, f"b{k}", timeout=1.0) for k in (0, n_st - 1)]
            if all(x is not None and x["last_seq"] == n - 1 for x in sts):
                caught = True
                break
            time.sleep(0.05)
        with lock:
            k_last = max(lat) if lat else None
            # from when the message carrying it was due (the k - 1 ticks in the sender not counted)
            backlog_s = lat[k_last] - (t0 + _due(k_last, k_m) * 0.01) if lat else float("nan")
        cores = (cpu_seconds(mon.pid) - c0) / (time.monotonic() - w0)
        sts = [status(s, f"b{k}", timeout=1.0) for k in range(0, n_st, max(1, n_st // 10))]
        accepted = sum(x["accepted"] for x in sts if x)
        sub.undeclare()
        with lock:
            d_all = np.array([lat[k] - (t0 + _due(k, k_m) * 0.01) for k in sorted(lat)]) * 1e3
            # steady state: the samples due after the first 2 s (every station has joined: new
            # stations cost publishers, slots and alert books once)
            d = np.array([lat[k] - (t0 + _due(k, k_m) * 0.01) for k in sorted(lat) if k >= 200]) * 1e3
        if a.segments:  # the latency over the run, segment by segment (does it drift?)
            step = int(round(a.segments * 100))
            for b0 in range(200, n, step):
                ks = [k for k in sorted(lat) if b0 <= k < b0 + step]
                dd = np.array([lat[k] - (t0 + _due(k, k_m) * 0.01) for k in ks])
                if dd.size:
                    print(
                        f"    samples due at {b0 / 100:5.1f}-{min(n, b0 + step) / 100:5.1f} s: p50 "
                        f"{np.percentile(dd, 50) * 1e3:6.1f}  p99 {np.percentile(dd, 99) * 1e3:6.1f} ms"
                    )
        s.close()
        stop(mon)
        hub.stop()
        # throughput kept: every sample estimated, the last one soon after it was due, the
        # generator on time; "keeps up" also asks the steady p99 latency below 100 ms
        kept = caught and backlog_s < 0.5 and accepted == n * len(sts) and sent["late_ticks"] < 0.05 * n
        ok = kept and backlog_s < 0.1 and np.percentile(d, 99) < 100.0
        rows.append((mode, k_m, n_st, d, backlog_s, cores, ok, sent["late_ticks"], n))
        print(
            f"{mode:10s} {k_m:2d}/msg {n_st:4d} stations x 100 Hz: latency p50 "
            f"{np.percentile(d, 50):7.2f} ms  p99 "
            f"{np.percentile(d, 99):8.2f} ms (from 2 s; p99 incl. the start {np.percentile(d_all, 99):7.1f})"
            f"  | last estimate {backlog_s * 1e3:7.1f} ms after its message was due"
            f"  | monitor {cores:4.2f} cores | generator late ticks {sent['late_ticks']}/{n}"
            f"  -> {'keeps up' if ok else ('throughput kept, p99 >= 100 ms' if kept else 'FALLS BEHIND')}",
            flush=True,
        )
    for mode, k_m in combos:
        best = max((r[2] for r in rows if r[0] == mode and r[1] == k_m and r[6]), default=0)
        print(
            f"{mode}, {k_m} sample(s) per message: most stations sustained {best} (estimates every "
            f"{a.estimate_every} sample(s))"
        )


def _due(sample: int, k_m: int) -> int:
    """The tick at which the message carrying ``sample`` was due."""
    return sample // k_m * k_m + k_m - 1


if __name__ == "__main__":
    main()
