"""The README's user paths, end to end, as a new user runs them: an empty HOME, the commands as
the README gives them (no port copied by hand), and what each prints checked: exit codes, no
traceback, the detections and estimates shown.

One test, in the order a user goes: run -> identify (text, --json) -> report -> export ->
stack with --web and --bridge while status and a MAVLink listener follow it -> regress with
JUnit -> a stack stopped with Ctrl-C.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.bus]

CLI = [sys.executable, "-m", "hoid_fsim.cli"]


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """A new user's environment: an empty HOME (the stack announces its hub under it), the
    machine's compiled-kernel cache kept warm (the compile notice has its own test)."""
    home = tmp_path_factory.mktemp("home")
    env = {k: v for k, v in os.environ.items() if k not in ("HOID_FSIM_RUNTIME_DIR", "XDG_RUNTIME_DIR")}
    env.update(HOME=str(home), PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    env.setdefault("NUMBA_CACHE_DIR", os.environ["NUMBA_CACHE_DIR"])
    return env, home


def sh(env, cwd, *args, timeout=300):
    p = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd)
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    return p


def test_the_readme_user_paths(user, tmp_path):
    env, home = user
    # 1. the main job: the first line comes at once, then the flight and its summary
    run = sh(env, tmp_path, "run", "tv12f-t5", "--out", "out/tv12f-t5")
    assert run.returncode == 0, run.stderr
    assert run.stderr.startswith("run: TV12F-T5, 86.9 s of flight, subject 1 of the paper population")
    out = run.stdout
    for det in ("LOOP-W", "PCUSUM", "CUSUM", "MA-Kedot"):
        assert f"  {det}" in out and "t_d = " in out
    s = json.loads((tmp_path / "out/tv12f-t5/summary.json").read_text())
    est, truth = s["estimates"]["median_last_20s"], s["estimates"]["truth_last_20s"]
    assert s["estimates"]["estimator"]["name"] == "iv"  # the unbiased estimates by default
    for k in ("wnm", "zeta_nm"):
        assert abs(est[k] / truth[k] - 1) < 0.3, (k, est[k], truth[k])
    assert all(s["detections"][d] is not None for d in ("LOOP-W", "PCUSUM", "CUSUM", "MA-Kedot"))
    rec = "out/tv12f-t5/recording.csv"

    # 2. identify, with and without --json: the same detections either way
    text = sh(env, tmp_path, "identify", rec, "--detect", "LOOP-W,CUSUM")
    td = s["detections"]["LOOP-W"]
    assert text.returncode == 0 and f"LOOP-W     1 detection(s): t_d {td:.2f} s" in text.stdout, text.stdout
    js = json.loads(sh(env, tmp_path, "identify", rec, "--detect", "LOOP-W,CUSUM", "--json").stdout)
    assert js["detections"]["LOOP-W"] == td and js["estimator"] == "iv"

    # 3. report on the run's folder, 4. export for MATLAB
    rep = sh(env, tmp_path, "report", "out/tv12f-t5", "--out", "out/report")
    assert rep.returncode == 0 and "LOOP-W" in rep.stdout, rep.stderr
    ev = json.loads((tmp_path / "out/report/report.json").read_text())
    assert ev["runs"][0]["t"]["LOOP-W"] == td  # one time origin
    exp = sh(env, tmp_path, "export", "out/tv12f-t5", "--mat", "out/tv12f-t5.mat")
    assert exp.returncode == 0 and (tmp_path / "out/tv12f-t5.mat").stat().st_size > 100_000, exp.stderr

    # 5. the stack with the station page and the MAVLink bridge, followed by status and a ground
    # station, all on their defaults
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:14550", dialect="common")
    heard: list = []
    done = threading.Event()

    def listen():
        while not done.is_set():
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None:
                heard.append(m.text)

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    stack = subprocess.Popen([*CLI, "stack", "tv12f-t5", "--web", "--bridge", "--out", "out/stack"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                             cwd=tmp_path)  # fmt: skip
    try:
        status = None
        end = time.monotonic() + 90
        while time.monotonic() < end and stack.poll() is None:
            p = sh(env, tmp_path, "status", "--json", "--timeout", "2", timeout=60)
            if p.returncode == 0:
                status = json.loads(p.stdout)
                if status.get("accepted", 0) > 3000:
                    break
            time.sleep(0.5)
        assert status is not None and status["station"] == "s1", "status never reached the stack's monitor"
        page = urllib.request.urlopen("http://127.0.0.1:8765/", timeout=5).read().decode()
        assert "hoid-fsim" in page.lower()
        so, se = stack.communicate(timeout=300)
    finally:
        if stack.poll() is None:
            stack.kill()
        done.set()
        th.join(2)
        gcs.close()
    assert stack.returncode == 0 and "Traceback" not in se, se[-3000:]
    assert "stack: hub on tcp/127.0.0.1:" in se and "monitoring station on http://127.0.0.1:8765/" in se
    assert "LOOP-W" in so and "t_d = " in so
    assert any(t.startswith("s1: LOOP-W adaptation") for t in heard), heard
    assert not (home / ".cache/hoid-fsim/run/stack-hub.json").exists()  # withdrawn at the end

    # 6. regress with JUnit, as CI runs it
    reg = sh(env, tmp_path, "regress", "tv12f-t5", "--junit", "out/regress.xml")
    assert reg.returncode == 0, reg.stdout + reg.stderr
    suite = ET.parse(tmp_path / "out/regress.xml").getroot()
    assert int(suite.get("tests")) >= 2 and suite.get("failures") == "0"

    # 7. Ctrl-C on a stack: every node stops, and it says what it kept and where
    stack = subprocess.Popen([*CLI, "stack", "tv12f-t5", "--realtime", "--out", "out/stopped"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                             cwd=tmp_path)  # fmt: skip
    bus = tmp_path / "out/stopped/bus.jsonl"
    end = time.monotonic() + 60
    while time.monotonic() < end and not (bus.is_file() and bus.stat().st_size > 200_000):
        time.sleep(0.2)
    stack.send_signal(signal.SIGINT)
    so, se = stack.communicate(timeout=120)
    assert stack.returncode == 130 and "Traceback" not in se, se[-3000:]
    assert "stack: interrupted, stopping every node" in se
    assert f"stack: stopped; {Path('out/stopped/bus.jsonl')}" in se and "logs in out/stopped/logs" in se
