"""The monitoring station end to end (issue #9): N stations flying TV12F-T5 in realtime over the
bus (hub, one monitor, N simulated pilots and sims), the station service, and headless Chromium
showing every station. Prints the delay from a loop sample on the bus (its sender's stamp) to
the frame that draws it in the page (p50, p99), and the page's frame rate.

    python benchmarks/bench_station.py [--stations 4] [--seconds 20] [--screenshot FILE.png]

``--screenshot`` saves the page at the end (use ``--stations 1 --seconds 60`` for one station
just after its CUSUM alert, as on the docs' station page).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from browser import chrome
from busutil import Hub, node, stop

from hoid_fsim.nodes.stack import free_port, wait_port


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stations", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=20.0, help="measured after the page is up")
    ap.add_argument("--screenshot", metavar="FILE.png")
    ap.add_argument("--width", type=int, default=1600)
    a = ap.parse_args()
    hub = Hub()
    port = free_port()
    procs = [node("monitor", "--connect", hub.endpoint, "--detect", "CUSUM,MA-Kedot")]
    d = None
    try:
        ids = [f"s{k + 1}" for k in range(a.stations)]
        for k, s in enumerate(ids):
            procs.append(
                node("pilot", "tv12f-t5", "--connect", hub.endpoint, "--station", s, "--subject", str(k + 1))
            )
        procs.append(node("station", "--connect", hub.endpoint, "--listen", f"127.0.0.1:{port}"))
        assert wait_port("127.0.0.1", port, 20)
        time.sleep(2.0)  # the monitor's warm-up
        for s in ids:
            procs.append(
                node(
                    "sim",
                    "tv12f-t5",
                    "--connect",
                    hub.endpoint,
                    "--station",
                    s,
                    "--engine",
                    "native",
                    "--realtime",
                    "--wait-for",
                    "pilot,monitor",
                    "--wait-timeout",
                    "60",
                )
            )
        d = chrome(a.width, 1100 if a.stations == 1 else 1500)
        d.get(f"http://127.0.0.1:{port}/")
        end = time.monotonic() + 30
        while (
            time.monotonic() < end
            and d.execute_script("return document.querySelectorAll('.station').length") < a.stations
        ):
            time.sleep(0.2)
        time.sleep(2.0)
        d.execute_script("hoidStats.lat = []; hoidStats.frames = 0;")
        t0 = time.monotonic()
        fps = []
        while time.monotonic() - t0 < a.seconds:
            time.sleep(1.0)
            fps.append(d.execute_script("return hoidStats.fps"))
        st = json.loads(d.execute_script("return JSON.stringify(hoidStats)"))
        lat = np.array(st["lat"]) * 1e3
        shown = d.execute_script("return document.querySelectorAll('.station').length")
        print(
            f"{a.stations} stations at 100 Hz, {shown} shown, {a.seconds:.0f} s: "
            f"sample -> page delay p50 {np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms "
            f"(n={lat.size}); page {st['frames'] / a.seconds:.1f} frames/s "
            f"(per-second readings min {min(fps):.1f}, median {np.median(fps):.1f})"
        )
        if a.screenshot:
            d.save_screenshot(a.screenshot)
            print(f"screenshot: {a.screenshot}")
    finally:
        if d is not None:
            d.quit()
        stop(*procs)
        hub.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
