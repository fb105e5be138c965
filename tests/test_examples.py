"""Every script of examples/ runs as its README says and prints what it promises."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from busutil import Hub, node, stop

EX = Path(__file__).resolve().parent.parent / "examples"


def script(name, *args, timeout=180, **kw):
    return subprocess.run(
        [sys.executable, str(EX / name), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        **kw,
    )


def test_every_example_is_listed_in_its_readme():
    listed = (EX / "README.md").read_text()
    for f in EX.glob("*.py"):
        assert f"`{f.name}`" in listed, f.name


@pytest.mark.slow
def test_a_detector_of_ones_own_runs_beside_the_shipped_ones():
    p = script("run_with_own_detector.py")
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[0].startswith("TV12F-T5: M = 45.96 s")
    own = next(x for x in lines if x.strip().startswith("ACTIVITY"))
    assert "alarm" in own and "LOOP-W" in p.stdout


@pytest.mark.slow
def test_replaying_a_recorded_csv(tmp_path):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "run",
            "tv12f-t5",
            "--engine",
            "native",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    p = script("replay_csv.py", tmp_path / "recording.csv")
    assert p.returncode == 0, p.stderr
    # the replay of the recording makes the live run's decision, and that one follows the change
    live = json.loads((tmp_path / "summary.json").read_text())
    t_alarm, (change,) = live["alarms"]["LOOP-W"], live["changes"]
    assert t_alarm is not None, live["alarms"]
    assert change < t_alarm < change + 10.0, live["alarms"]
    assert "iv estimates" in p.stdout and f"LOOP-W  alarms at {t_alarm:.2f} s" in p.stdout, p.stdout


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.bus
def test_own_simulator_support_client_and_ground_station_on_one_bus():
    hub = Hub()
    port = _udp_port()
    mon = node("monitor", "--connect", hub.endpoint)
    br = node(
        "bridge", "--connect", hub.endpoint, "--station", "sim7", "--mavlink", f"udpout:127.0.0.1:{port}"
    )
    follow = [
        subprocess.Popen(
            [
                sys.executable,
                str(EX / "support_client.py"),
                "--connect",
                hub.endpoint,
                "--station",
                "sim7",
                "--seconds",
                "60",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        ),
        subprocess.Popen(
            [
                sys.executable,
                str(EX / "ground_station.py"),
                "--listen",
                f"udpin:127.0.0.1:{port}",
                "--seconds",
                "40",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        ),
    ]
    try:
        sim = script("own_simulator.py", "--connect", hub.endpoint, "--station", "sim7", timeout=120)
        client, gcs = (p.communicate(timeout=90) for p in follow)
    finally:
        for p in follow:
            if p.poll() is None:
                p.kill()
        stop(mon, br)
        hub.stop()
    assert sim.returncode == 0, sim.stderr
    assert "alert: adaptation raised LOOP-W" in sim.stdout and "settled" in sim.stdout, sim.stdout
    assert "LOOP-W adaptation raised" in client[0] and "LOOP-W adaptation settled" in client[0], client
    assert "estimate Ke" in client[0]
    assert "STATUSTEXT severity 4: sim7: LOOP-W adaptation" in gcs[0] and "HO_Kedot" in gcs[0], gcs


@pytest.mark.slow
def test_the_readmes_python_example_runs(tmp_path, monkeypatch, capsys):
    readme = (EX.parent / "README.md").read_text()
    block = readme.split("### From Python", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    exec(compile(block, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "'Kedot'" in out and "LOOP-W [(" in out
    assert (tmp_path / "out" / "run3" / "summary.json").is_file()
