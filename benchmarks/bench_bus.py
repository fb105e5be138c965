"""Benchmark of the bus monitor (prints figures; not a test).

    python benchmarks/bench_bus.py [--stations 50,100,200,300] [--seconds 10] [--estimate-every 1]
                                   [--detect CUSUM,MA-Kedot]

Real processes on 127.0.0.1: a hub, one ``hoid-fsim monitor``, and a load generator publishing
N stations' ``hoid/bK/loop`` at 100 Hz each (real e, u from a simulated TV12F run, so the
estimator and detectors do their normal work). For each N it reports

- the sample -> estimate latency of station b0 over the bus (p50 / p99): from the moment the
  generator was due to publish a sample (its schedule, so a late generator counts against us)
  to the moment this process receives the monitor's estimate of that sample;
- whether the monitor kept up: every sample of every station estimated by the end, with the
  final backlog, and the monitor process's CPU use (cores);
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


def generator(endpoint, n_stations, seconds):
    """Child process: N stations at 100 Hz; prints its start time and what it sent."""
    import zenoh

    from hoid_fsim.bus.session import open_session

    e, u = signals()
    s = open_session("client", connect=[endpoint])
    pubs = [
        s.declare_publisher(f"hoid/b{k}/loop", congestion_control=zenoh.CongestionControl.BLOCK)
        for k in range(n_stations)
    ]
    time.sleep(1.0)
    n = int(seconds * 100)
    t0 = time.time() + 0.2
    print(json.dumps({"t0": t0}), flush=True)
    late = 0
    for i in range(n):
        due = t0 + i * 0.01
        left = due - time.time()
        if left > 0:
            time.sleep(left)
        elif left < -0.01:
            late += 1
        j = i % e.size
        for k, p in enumerate(pubs):
            p.put(payload(i, float(e[(j + 37 * k) % e.size]), float(u[(j + 37 * k) % e.size]), stamp=due))
    print(json.dumps({"sent": n, "late_ticks": late}), flush=True)
    time.sleep(0.5)
    s.close()


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def in_process_cost(n=8000, estimate_every=1, names=("CUSUM", "MA-Kedot")):
    from hoid_fsim.monitor import monitor_factory
    from hoid_fsim.nodes.monitor import StationMonitor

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


def main():
    from busutil import Hub, node, status, stop

    from hoid_fsim.bus.session import open_session
    from hoid_fsim.detect.names import parse_names

    ap = argparse.ArgumentParser()
    ap.add_argument("--stations", default="50,100,200,300")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--estimate-every", type=int, default=1)
    ap.add_argument("--detect", default="CUSUM,MA-Kedot", help="the monitor's detectors (default: its own)")
    ap.add_argument(
        "--pin", action="store_true", help="monitor alone on CPU 1; hub, generator and this process on CPU 0"
    )
    ap.add_argument("--role", default="main")
    ap.add_argument("--endpoint")
    ap.add_argument("--n", type=int)
    a = ap.parse_args()
    if a.role == "generator":
        return generator(a.endpoint, a.n, a.seconds)

    if a.pin:
        os.sched_setaffinity(0, {0})  # children inherit: the hub and the generator
    names = parse_names(a.detect)
    per, per_monitor = in_process_cost(estimate_every=a.estimate_every, names=names)
    print(
        f"in-process: StationMonitor.on_loop {per * 1e6:.1f} us/sample (decode, sequencing, "
        f"estimator, {' + '.join(names)}, estimate message), Monitor.update alone "
        f"{per_monitor * 1e6:.1f} us -> {1 / (per * 100):.0f} stations at 100 Hz per core"
    )
    rows = []
    for n_st in [int(x) for x in a.stations.split(",")]:
        hub = Hub()
        args = [
            "monitor",
            "--connect",
            hub.endpoint,
            "--estimate-every",
            str(a.estimate_every),
            "--detect",
            ",".join(names),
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
            backlog_s = lat[k_last] - (t0 + k_last * 0.01) if lat else float("nan")
        cores = (cpu_seconds(mon.pid) - c0) / (time.monotonic() - w0)
        sts = [status(s, f"b{k}", timeout=1.0) for k in range(0, n_st, max(1, n_st // 10))]
        accepted = sum(x["accepted"] for x in sts if x)
        sub.undeclare()
        with lock:
            d = np.array([lat[k] - (t0 + k * 0.01) for k in sorted(lat)]) * 1e3
        s.close()
        stop(mon)
        hub.stop()
        ok = (
            caught
            and backlog_s < 0.1
            and np.percentile(d, 99) < 100.0
            and accepted == n * len(sts)
            and sent["late_ticks"] < 0.05 * n
        )
        rows.append((n_st, d, backlog_s, cores, ok, sent["late_ticks"], n))
        print(
            f"{n_st:4d} stations x 100 Hz: latency p50 {np.percentile(d, 50):7.2f} ms  p99 "
            f"{np.percentile(d, 99):8.2f} ms  | last estimate {backlog_s * 1e3:7.1f} ms after its sample"
            f"  | monitor {cores:4.2f} cores | generator late ticks {sent['late_ticks']}/{n}"
            f"  -> {'keeps up' if ok else 'FALLS BEHIND'}",
            flush=True,
        )
    best = max((r[0] for r in rows if r[4]), default=0)
    print(
        f"most stations sustained: {best} (estimates every {a.estimate_every} sample(s)); "
        f"in-process cost alone would allow {1 / (per * 100):.0f} per core"
    )


if __name__ == "__main__":
    main()
