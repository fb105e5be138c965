"""``hoid-fsim status``: a running monitor's view of a station, over a real hub."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from busutil import Hub, node, stop

from hoid_fsim.bus.schema import encode, make
from hoid_fsim.bus.session import open_session
from hoid_fsim.commands.status import format_status

pytestmark = pytest.mark.bus  # real zenoh sessions and node processes on 127.0.0.1


def _status(*args):
    return subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "status", *args],
                          capture_output=True, text=True, timeout=60)  # fmt: skip


@pytest.mark.slow
def test_status_shows_the_stream_and_the_flights_alerts():
    hub = Hub()
    mon = node("monitor", "--connect", hub.endpoint, "--detect", "CUSUM")
    s = open_session("client", connect=[hub.endpoint])
    try:
        pub = s.declare_publisher("hoid/s7/loop")
        end = time.monotonic() + 30.0
        while not [r for r in s.liveliness().get("hoid/*/node/monitor", timeout=0.5) if r.ok]:
            assert time.monotonic() < end, "the monitor did not come up"
        time.sleep(0.5)  # its subscription reaches the hub
        for i in range(300):
            pub.put(encode(make("hoid.loop", i, "r9", t=i * 0.01, e=0.1, u=0.01 * (i % 7))))
            time.sleep(0.001)
        end = time.monotonic() + 20.0
        while True:  # the monitor works through its queue
            r = _status("--connect", hub.endpoint, "--station", "s7", "--json")
            assert r.returncode == 0, r.stderr
            st = json.loads(r.stdout)
            if st["accepted"] + st["missing"] >= 300 or time.monotonic() > end:
                break
            time.sleep(0.5)
        assert st["run"] == "r9" and st["accepted"] == 300 and st["adaptations"] == []
        text = _status("--connect", hub.endpoint, "--station", "s7").stdout
        assert "300 accepted" in text and "adaptation alerts of the flight: 0" in text
        none = _status("--connect", hub.endpoint, "--station", "nobody", "--timeout", "1")
        assert none.returncode == 2 and "no monitor answered for station nobody" in none.stderr
    finally:
        s.close()
        stop(mon)
        hub.stop()
    bad = _status("--station", "a b")
    assert bad.returncode == 2 and "station" in bad.stderr


def test_the_alert_list_reads_before_and_after():
    st = {"station": "s1", "run": "r", "received": 5, "accepted": 5, "rejected": {"field": 0},
          "missing": 0, "gaps": 0, "last_t": 1.0, "estimator": {"status": "OK", "last": {"Ke": 0.07}},
          "adaptations": [{"id": "r:GLR:1", "state": "settled", "t_d": 60.0, "t_alarm": 66.0,
                           "before": {"Ke": 0.09, "Kedot": 0.04}, "after": {"Ke": 0.07, "Kedot": 0.08}},
                          {"id": "r:GLR:2", "state": "raised", "t_d": 160.0, "t_alarm": 166.0,
                           "before": {"Ke": 0.07, "Kedot": 0.08}}]}  # fmt: skip
    text = format_status(st)
    assert "r:GLR:1  settled" in text and "Kedot 0.04 -> 0.08" in text
    assert "r:GLR:2  raised" in text and "Ke 0.07 -> ?" in text


def test_status_finds_a_stacks_announced_hub_and_fails_fast_without_one(tmp_path, monkeypatch):
    # a stack announces its hub (a free port) where clients look first: status needs no --connect
    monkeypatch.setenv("HOID_FSIM_RUNTIME_DIR", str(tmp_path))
    from hoid_fsim.bus.session import announce_hub, announced_hub, hub_file, withdraw_hub

    t0 = time.monotonic()
    r = _status("--timeout", "1")  # nothing announced, nothing on 7447
    took = time.monotonic() - t0
    assert r.returncode == 2 and "no hub answered at tcp/127.0.0.1:7447 (the default hub)" in r.stderr
    assert ".rs:" not in r.stderr and "Traceback" not in r.stderr
    assert took < 8.0, f"status --timeout 1 took {took:.1f} s without a hub"
    hub = Hub()
    try:
        announce_hub(hub.endpoint)
        assert announced_hub()["endpoint"] == hub.endpoint
        r = _status("--station", "s1", "--timeout", "1")  # no monitor: the hub answers, nobody else
        assert r.returncode == 2 and "no monitor answered for station s1" in r.stderr, r.stderr
        withdraw_hub(hub.endpoint)
        assert not hub_file().exists()
    finally:
        hub.stop()
    # an announcement whose process has gone is ignored
    hub_file().write_text(json.dumps({"endpoint": "tcp/127.0.0.1:1", "pid": 2**22 + 7, "out": ""}))
    assert announced_hub() is None
