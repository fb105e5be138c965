"""Benchmark of the MAVLink bridge (prints figures; not a test).

    python benchmarks/bench_bridge.py [--alerts 400] [--hz 20]

A hub and a ``hoid-fsim bridge`` process on 127.0.0.1; this process publishes alerts on the bus
(as the monitor does) and receives the bridge's datagrams with pymavlink. Latency = arrival of
the STATUSTEXT datagram minus the alert's own ``stamp`` (set when the alert is published), the
same wall clock on one machine. Run unsigned and signed in the same run (ratio reported).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))


def run(n, hz, signed, tmp):
    from busutil import Hub, node, stop
    from test_bridge import _wait_token, receiver, udp_port

    from hoid_fsim.bridge.mavlink import passphrase_key
    from hoid_fsim.bus.schema import encode, make
    from hoid_fsim.bus.session import open_session

    hub = Hub()
    port = udp_port()
    extra = []
    key = None
    if signed:
        with open(os.path.join(tmp, "key"), "w") as f:
            f.write("bench-passphrase\n")
        extra = ["--signing-key", os.path.join(tmp, "key")]
        key = passphrase_key("bench-passphrase")
    rx = receiver(port, key)
    br = node(
        "bridge",
        "--connect",
        hub.endpoint,
        "--station",
        "s1",
        "--mavlink",
        f"udpout:127.0.0.1:{port}",
        *extra,
    )
    s = open_session("client", connect=[hub.endpoint])
    try:
        assert _wait_token(s, "bridge")
        pub = s.declare_publisher("hoid/s1/alert")
        stamps = {}
        lat = []
        for i in range(n):
            text = f"CUSUM adaptation t_d={i:.2f}s alarm={i + 2:.2f}s"
            msg = make(
                "hoid.alert",
                i,
                "bench",
                kind="adaptation",
                severity="warning",
                text=text,
                detector="CUSUM",
                t_d=float(i),
                t_alarm=float(i + 2),
            )
            stamps["s1: " + text] = msg["stamp"]
            pub.put(encode(msg))
            end = time.monotonic() + 1.0 / hz
            while time.monotonic() < end:
                m = rx.recv_match(type="STATUSTEXT", blocking=True, timeout=max(0.0, end - time.monotonic()))
                if m is not None and m.text in stamps:
                    lat.append(time.time() - stamps.pop(m.text))
        end = time.monotonic() + 2
        while stamps and time.monotonic() < end:
            m = rx.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None and m.text in stamps:
                lat.append(time.time() - stamps.pop(m.text))
        return np.asarray(lat) * 1e3, len(stamps)
    finally:
        s.close()
        stop(br)
        rx.close()
        hub.stop()


def main():
    import tempfile

    ap = argparse.ArgumentParser()
    ap.add_argument("--alerts", type=int, default=400)
    ap.add_argument("--hz", type=float, default=20.0)
    a = ap.parse_args()
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for signed in (False, True):
            lat, lost = run(a.alerts, a.hz, signed, tmp)
            res[signed] = lat
            print(
                f"{'signed  ' if signed else 'unsigned'}: {lat.size} alerts, {lost} lost; "
                f"bus alert -> MAVLink datagram p50 {np.percentile(lat, 50):.2f} ms, "
                f"p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms"
            )
    print(f"signed / unsigned p50 ratio {np.percentile(res[True], 50) / np.percentile(res[False], 50):.2f}")


if __name__ == "__main__":
    main()
