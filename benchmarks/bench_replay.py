"""The station's replay of a long recording (issue #34; not a test: prints figures): peak
resident memory of ``hoid-fsim station --replay FILE`` while it plays the whole file, and what
the page's state says at the end (the run ended, every loop sample seen).

    python benchmarks/bench_replay.py FILE [--speed 100] [--screenshot FILE.png]

FILE: a recorder's ``bus.jsonl`` (or its folder), e.g. the soak's one-hour one
(``python benchmarks/soak.py --out out/soak`` writes ``out/soak/bus.jsonl``). ``--screenshot``
also loads the page in headless Chromium at the end and saves it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from hoid_fsim.nodes.stack import free_port, wait_port


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--speed", type=float, default=100.0)
    ap.add_argument("--screenshot", default=None)
    a = ap.parse_args()
    path = Path(a.file)
    size = (path / "bus.jsonl" if path.is_dir() else path).stat().st_size / 1e6
    port = free_port()
    cmd = [sys.executable, "-m", "hoid_fsim.cli", "station", "--replay", str(path), "--speed", str(a.speed)]
    log = open(Path(tempfile.gettempdir()) / f"bench_replay-{port}.log", "w+")  # never a full pipe
    p = subprocess.Popen([*cmd, "--listen", f"127.0.0.1:{port}"], stderr=log, text=True)
    peak, t0, state = 0.0, time.monotonic(), {}
    deadline = t0 + 3600.0 / a.speed * 3 + 120  # a file with no end event must not hang it
    try:
        if not wait_port("127.0.0.1", port, 60):
            log.seek(0)
            print(log.read() or "the station did not listen")
            return 1
        url = f"http://127.0.0.1:{port}"
        while True:
            peak = max(peak, rss_mb(p.pid))
            with urllib.request.urlopen(url + "/api/state", timeout=10) as r:
                state = json.loads(r.read())
            st = next(iter(state.get("stations", {}).values()), {})
            if st.get("ended") and time.monotonic() - t0 > 2:
                break
            if p.poll() is not None or time.monotonic() > deadline:
                log.seek(0)
                print("the station exited or the replay did not end:", log.read())
                return 1
            time.sleep(0.25)
        wall = time.monotonic() - t0
        if a.screenshot:
            from browser import chrome

            drv = chrome(1400, 900)
            try:
                drv.get(url + "/")
                time.sleep(3.0)
                drv.save_screenshot(a.screenshot)
            finally:
                drv.quit()
        peak = max(peak, rss_mb(p.pid))
    finally:
        p.terminate()
        p.wait(15)
    print(f"replay of {path} ({size:.0f} MB) at {a.speed:g}x: {wall:.0f} s")
    print(f"  station peak RSS {peak:.0f} MB")
    print(
        f"  page state: run {st.get('run')} ended {st.get('ended')} at t = {st.get('t')} s, "
        f"{st.get('samples')} loop samples, scenario {st.get('scenario')}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
