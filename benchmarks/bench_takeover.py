"""Benchmark of monitor takeover across hosts (prints figures; not a test; needs root).

    python benchmarks/bench_takeover.py [--kills 20]

Three network namespaces of our own on a veth bridge, a zenoh router on each (the set-up of
``tests/test_multihost.py``): sims on hosts 1 and 2 (8 stations at 100 Hz), a monitor of group
``g`` on each, a MAVLink bridge and a listener on host 3. Each round SIGKILLs one monitor (the
two in turn), times every one of its stations from the kill to its ``monitor_takeover`` alert
arriving at host 3, and from that alert to the new estimator's first usable (OK) estimate, then
restarts the killed monitor and waits until it has its stations back. At the end host 1's cable
is cut for 3 s and restored.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))


def main():
    from netns import netns_unavailable
    from test_multihost import run_hosts

    ap = argparse.ArgumentParser()
    ap.add_argument("--kills", type=int, default=20)
    a = ap.parse_args()
    why = netns_unavailable()
    if why:
        sys.exit(f"bench_takeover: {why}")
    with tempfile.TemporaryDirectory() as tmp:
        delays, warm, (lost, back, moved), dead = run_hosts(Path(tmp), a.kills)
    d = np.array(delays) * 1e3
    w = np.array(warm) * 1e3
    print(f"{a.kills} kills, {d.size} station takeovers (4 stations per monitor)")
    print(
        f"kill -> monitor_takeover alert at host 3: min {d.min():.0f}  median {np.median(d):.0f}  "
        f"p95 {np.percentile(d, 95):.0f}  max {d.max():.0f} ms"
    )
    if w.size:
        print(
            f"takeover -> first usable estimate (the new estimator's warm-up): min {w.min():.0f}  "
            f"median {np.median(w):.0f}  max {w.max():.0f} ms ({w.size} of {d.size} seen)"
        )
    print(
        f"cable cut 3 s: stream_lost for {sorted(lost)}, stream_resumed for {sorted(back)}; "
        f"stations moved to another monitor: {moved}"
    )
    print(f"processes that died on their own: {dead or 'none'}")


if __name__ == "__main__":
    main()
