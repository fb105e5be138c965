"""The monitoring station: per-station views (no I/O), the web service (token, read-only,
replay) and an end-to-end test in headless Chromium during a run over the bus."""

import json
import math
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from busutil import Hub, node, stop

from hoid_fsim.bus.schema import encode, make
from hoid_fsim.nodes.stack import free_port, wait_port
from hoid_fsim.station.server import is_loopback
from hoid_fsim.station.state import Views


def _loop(run, i, e, button=False, t0=0.0):
    return encode(make("hoid.loop", i, run, None, t=t0 + i * 0.01, e=e, u=0.1 * e, button=button))


def test_views_show_samples_sent_in_blocks_as_the_same_samples_one_by_one():
    """A sim with ``--block N`` sends ``hoid.loops``: the page gets every sample of a block as it
    would have got each alone (the RMS, the pushes, the decimated trace), and a sample whose
    numbers are not finite is refused alone."""
    rng = np.random.default_rng(4)
    e = rng.standard_normal(400)
    press = set(range(100, 130))
    one, blocks = Views(history_s=5.0, decimate=2), Views(history_s=5.0, decimate=2)
    for i in range(400):
        assert one.on_message("s1", "loop", _loop("r1", i, float(e[i]), i in press), i * 0.01)
    for k in range(0, 400, 25):
        i = list(range(k, k + 25))
        ei = [float(e[j]) for j in i]
        msg = make("hoid.loops", k // 25, "r1", None, seqs=i, t=[j * 0.01 for j in i], e=ei,
                   u=[0.1 * x for x in ei], button=[j in press for j in i])  # fmt: skip
        assert blocks.on_message("s1", "loops", encode(msg), i[-1] * 0.01)
    a, b = (v.summary(4.0)["stations"]["s1"] for v in (one, blocks))
    assert a["rms_window"] == b["rms_window"] and a["samples"] == b["samples"] == 400
    fa, fb = (v.frame(4.0)["stations"]["s1"] for v in (one, blocks))
    assert fa["pushes"] == fb["pushes"] == pytest.approx([1.0])
    assert [r[:3] for r in fa["loop"]] == [r[:3] for r in fb["loop"]]
    hole = make("hoid.loops", 99, "r1", None, seqs=[400, 401], t=[4.0, 4.01], e=[None, 0.5], u=[0.0, 0.05])
    assert blocks.on_message("s1", "loops", encode(hole), 4.01)
    assert blocks.rejected == {"nonfinite": 1} and blocks.summary(5.0)["stations"]["s1"]["samples"] == 401
    short = make("hoid.loops", 100, "r1", None, seqs=[402, 403], t=[4.02, 4.03], e=[0.1, 0.2], u=[0.0, 0.1],
                 button=[False])  # fmt: skip
    assert not blocks.on_message("s1", "loops", encode(short), 4.03)
    assert blocks.rejected == {"nonfinite": 1, "field": 1}


def test_views_rms_pushes_runs_and_rejects():
    v = Views(history_s=5.0, decimate=2)
    start = make("hoid.event", 0, "r1", None, kind="start", t=0.0, dt=0.01, i_window=100, scenario="X", M=3.0)
    assert v.on_message("s1", "event", encode(start), 0.0)
    rng = np.random.default_rng(3)
    e = rng.standard_normal(1000)
    press = set(range(300, 330)) | set(range(600, 601))  # a held press and a one-sample tap
    for i in range(1000):
        assert v.on_message("s1", "loop", _loop("r1", i, float(e[i]), i in press), i * 0.01)
    bad = [
        b"{",
        encode(make("hoid.loop", 1, "r1", None, t=0.0, e=1.0, u=0.0))[:-2],
        json.dumps({"schema": "hoid.loop", "version": 2}).encode(),
        encode(make("hoid.estimate", 1, "r1", None, t=0.0, e=1.0, u=0.0)),
    ]
    for b in bad:
        assert not v.on_message("s1", "loop", b, 1.0)
    sc = v.summary(10.0)["stations"]["s1"]
    assert sc["rms_window"] == pytest.approx(math.sqrt(np.mean(e[100:] ** 2)), rel=1e-12)
    recent = e[np.arange(1000) * 0.01 >= 9.99 - 10.0]
    assert sc["rms_recent"] == pytest.approx(math.sqrt(np.mean(recent**2)), rel=1e-9)
    assert sc["samples"] == 1000 and sc["age_s"] == pytest.approx(10.0 - 9.99)
    assert sum(v.rejected.values()) == len(bad)
    f = v.frame(10.0)["stations"]["s1"]
    assert f["pushes"] == pytest.approx([3.0, 6.0])
    assert len(f["loop"]) == 500  # every 2nd sample
    assert v.frame(10.0)["stations"]["s1"]["loop"] == []  # taken once
    snap = v.snapshot(10.0)["stations"]["s1"]
    assert (
        snap["reset"] and len(snap["loop"]) == 251 and snap["loop"][-1][0] == pytest.approx(9.99)
    )  # samples 2, 4, ... kept
    # the monitor's status (polled from its queryable): data quality per station
    status = encode(
        dict(
            schema="hoid.status",
            version=1,
            seq=0,
            stamp=1.0,
            run="r1",
            accepted=990,
            missing=4,
            gaps=1,
            lost=False,
            runs=1,
            rejected={"malformed": 2, "nonfinite": 1, "duplicate": 0},
            estimator={"healthy": True},
        )
    )
    assert v.on_status("s1", status) and not v.on_status("s1", b"{}")
    mon = v.summary(10.0)["stations"]["s1"]["monitor"]
    assert mon == {
        "accepted": 990,
        "missing": 4,
        "gaps": 1,
        "lost": False,
        "runs": 1,
        "rejected": 3,
        "healthy": True,
    }
    # a new run resets the view
    assert v.on_message("s1", "loop", _loop("r2", 0, 0.5), 11.0)
    sc = v.summary(11.0)["stations"]["s1"]
    assert sc["run"] == "r2" and sc["samples"] == 1 and sc["scenario"] is None
    # an alert of another run is not this run's
    v.on_message(
        "s1",
        "alert",
        encode(make("hoid.alert", 0, "r1", None, kind="adaptation", severity="warning", text="old")),
        11.0,
    )
    assert v.frame(11.0)["stations"]["s1"]["alerts"] == []


def test_an_adaptation_alert_is_one_detection_raised_then_settled():
    # the page counts the raised alerts that are not settled: the view must keep each alert's
    # id and state, and an alert delivered twice is one
    v = Views()
    v.on_message("s1", "loop", _loop("r1", 0, 0.1), 0.0)
    for state, n_seq in (("raised", 0), ("raised", 1), ("settled", 2)):  # the raised one twice
        msg = make(
            "hoid.alert",
            n_seq,
            "r1",
            None,
            kind="adaptation",
            severity="warning",
            text="LOOP",
            detector="LOOP",
            t_d=50.0,
            t_alarm=54.0,
            id="r1:LOOP:1",
            n=1,
            state=state,
            before={"Ke": 0.09},
            **({"after": {"Ke": 0.07}, "t_settled": 64.0} if state == "settled" else {}),
        )
        assert v.on_message("s1", "alert", encode(msg), 1.0)
    alerts = v.snapshot(2.0)["stations"]["s1"]["alerts"]
    assert [(a["id"], a["state"]) for a in alerts] == [("r1:LOOP:1", "raised"), ("r1:LOOP:1", "settled")]
    assert alerts[1]["after"] == {"Ke": 0.07} and alerts[1]["t_settled"] == 64.0
    assert len([a for a in alerts if a["kind"] == "adaptation" and a["state"] != "settled"]) == 1


def test_loopback_rule():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5") and not is_loopback("lab-pc")


def _get(url, headers=None):
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.read(), r.headers
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), exc.headers


@pytest.mark.bus
@pytest.mark.slow
def test_station_token_and_replay(tmp_path):
    """A token-protected station replaying a recording: 401 without the token; the page, the
    static assets (by cookie) and the state with it; the replay reaches the end of the run."""
    from test_report import write_recording

    rec = write_recording(tmp_path / "r", tv=True, pushes=[46.0], alerts=[("CUSUM", 47.5)])
    port = free_port()
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "station",
            "--replay",
            str(rec),
            "--speed",
            "10",
            "--listen",
            f"127.0.0.1:{port}",
            "--token",
            "s3cret",
        ],
        stderr=subprocess.DEVNULL,
    )
    try:
        assert wait_port("127.0.0.1", port, 20)
        base = f"http://127.0.0.1:{port}"
        assert _get(base + "/")[0] == 401
        assert _get(base + "/api/state")[0] == 401
        assert _get(base + "/static/station.js")[0] == 401
        assert _get(base + "/?token=wrong")[0] == 401
        st, body, hdr = _get(base + "/?token=s3cret")
        assert st == 200 and b"station.js" in body
        cookie = hdr["Set-Cookie"].split(";")[0]
        assert _get(base + "/static/vendor/uPlot.iife.min.js", {"Cookie": cookie})[0] == 200
        assert _get(base + "/api/state", {"Authorization": "Bearer s3cret"})[0] == 200
        end = time.monotonic() + 30
        while time.monotonic() < end:  # 86.9 s of run at 10x
            s = json.loads(_get(base + "/api/state", {"Authorization": "Bearer s3cret"})[1])
            if s["stations"].get("s1", {}).get("ended"):
                break
            time.sleep(0.5)
        s1 = s["stations"]["s1"]
        assert s1["ended"] and s1["samples"] == 8692 and s["info"]["mode"] == "replay"
        assert s1["scenario"] == "TV12F-T5"
    finally:
        p.send_signal(signal.SIGINT)
        p.wait(15)
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "station", "--replay", str(tmp_path / "nope.jsonl")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert p.returncode == 2 and "no recorder file" in p.stderr


def _text(d, css):
    from selenium.webdriver.common.by import By

    els = d.find_elements(By.CSS_SELECTOR, css)
    return els[0].text if els else None


def _until(pred, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            r = pred()
        except Exception:  # the page is being rebuilt
            r = None
        if r:
            return r
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _pid(pattern):
    out = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout.split()
    assert len(out) == 1, (pattern, out)
    return int(out[0])


@pytest.mark.bus
@pytest.mark.browser
@pytest.mark.slow
def test_station_in_chromium_during_a_stack_run(tmp_path):
    """The page during ``hoid-fsim stack tv12f-t5 --realtime --web``: estimates, RMS(e) and an
    alert appear and update; a hung sim shows as stale; after the service restarts the page
    reconnects."""
    import os

    from browser import chrome

    ep = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    stack = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "stack",
            "tv12f-t5",
            "--realtime",
            "--speed",
            "2",
            "--engine",
            "native",
            "--listen",
            ep,
            "--web",
            f"127.0.0.1:{port}",
            "--out",
            str(tmp_path / "stack"),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    web2 = None
    d = None
    try:
        assert wait_port("127.0.0.1", port, 60), "the stack's station did not start"
        d = chrome()
        d.get(f"http://127.0.0.1:{port}/")
        _until(lambda: _text(d, "#conn") == "connected", 20, "the page to connect")
        panel = '.station[data-station="s1"]'
        _until(lambda: _text(d, panel + " .rms-window") not in (None, "–"), 60, "RMS(e)")

        def kedot():  # the shown estimate, None while there is none ("–": status not OK)
            t = _text(d, panel + " .est-Kedot")
            return t if t not in (None, "–") else None

        # one read per check: the value may go to "–" between two reads (a NEG_REAL_POLE sample)
        k1 = _until(kedot, 30, "an estimate")
        n1 = int(_text(d, panel + " .samples"))
        _until(lambda: kedot() not in (None, k1), 5, "the estimate to update")
        _until(lambda: int(_text(d, panel + " .samples")) > n1 + 100, 5, "samples to advance")
        rms = float(_text(d, panel + " .rms-window").rstrip("°"))
        assert 0.1 < rms < 5
        assert _text(d, panel + " .badge") == "live"
        _until(lambda: "accepted" in (_text(d, panel + " .mon") or ""), 10, "the monitor's status")
        # a hung sim: the panel says stale within ~1 s, and live again after
        sim = _pid(f"hoid_fsim.cli sim tv12f-t5 .*{ep}")
        os.kill(sim, signal.SIGSTOP)
        try:
            _until(lambda: (_text(d, panel + " .badge") or "").startswith("STALE"), 5, "STALE")
        finally:
            os.kill(sim, signal.SIGCONT)
        _until(lambda: _text(d, panel + " .badge") == "live", 10, "live again")
        # the first adaptation alert (LOOP-W's t_alarm ~ 49 s of the run, ~25 s of wall time at 2x)
        _until(lambda: "adaptation" in (_text(d, panel + " ul.alerts") or ""), 60, "an adaptation alert")
        assert any(n in _text(d, panel + " .detsum") for n in ("LOOP-W", "CUSUM", "MA-Kedot"))
        assert d.execute_script("return hoidStats.fps") > 5
        # the service restarts: the page says so, then reconnects and shows live data again
        web = _pid(f"hoid_fsim.cli station --listen 127.0.0.1:{port}")
        os.kill(web, signal.SIGTERM)
        _until(lambda: "lost" in (_text(d, "#conn") or ""), 10, "the page to see the loss")
        web2 = node("station", "--connect", ep, "--listen", f"127.0.0.1:{port}")
        assert wait_port("127.0.0.1", port, 20)
        _until(lambda: _text(d, "#conn") == "connected", 20, "the page to reconnect")
        n2 = _until(lambda: int(_text(d, panel + " .samples") or 0), 20, "samples after the reconnect")
        time.sleep(1.0)
        # and they go on coming, unless the flight ended in that second (87 s at 2x: a loaded
        # machine reaches this point late; n2 > 0 already shows data after the reconnect)
        assert int(_text(d, panel + " .samples")) > n2 or _text(d, panel + " .badge") == "run ended"
        assert d.execute_script("return hoidStats.reconnects") >= 1
        out, err = stack.communicate(timeout=120)
        assert stack.returncode == 0, err[-2000:]
        summ = json.loads(out)
        assert summ["sim"]["reason"] == "complete"
    finally:
        if d is not None:
            d.quit()
        stop(web2, stack)


@pytest.mark.bus
@pytest.mark.slow
def test_station_survives_a_hub_restart(tmp_path):
    """The station's zenoh session reconnects by itself: samples published after the hub came
    back reach the page's state again."""
    import threading

    from hoid_fsim.bus.session import open_session

    hub = Hub()
    port = free_port()
    web = node("station", "--connect", hub.endpoint, "--listen", f"127.0.0.1:{port}")
    stop_pub = threading.Event()
    try:
        assert wait_port("127.0.0.1", port, 20)
        s = open_session("client", connect=[hub.endpoint])

        def publish():
            pub = s.declare_publisher("hoid/hr/loop")
            i = 0
            while not stop_pub.is_set():
                try:
                    pub.put(_loop("run1", i, math.sin(i * 0.05)))
                except Exception:
                    pass  # the hub is down: this sample is lost
                i += 1
                time.sleep(0.01)

        th = threading.Thread(target=publish, daemon=True)
        th.start()

        def samples():
            st, body, _ = _get(f"http://127.0.0.1:{port}/api/state")
            return json.loads(body)["stations"].get("hr", {}).get("samples", 0) if st == 200 else 0

        _until(lambda: samples() > 50, 20, "samples before the restart")
        hub.kill()
        time.sleep(1.0)
        n_down = samples()
        hub.start()
        _until(lambda: samples() > n_down + 100, 30, "samples after the hub came back")
        age = json.loads(_get(f"http://127.0.0.1:{port}/api/state")[1])["stations"]["hr"]["age_s"]
        assert age < 1.0
    finally:
        stop_pub.set()
        stop(web)
        hub.stop()


@pytest.mark.bus
@pytest.mark.slow
def test_station_ignores_what_browsers_send(tmp_path):
    """Read-only: text, binary and oversized messages from a WebSocket client change nothing and
    crash nothing; other clients keep getting frames."""
    import asyncio

    import aiohttp
    from test_report import write_recording

    rec = write_recording(tmp_path / "r", tv=True)
    port = free_port()
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "station",
            "--replay",
            str(rec),
            "--speed",
            "5",
            "--listen",
            f"127.0.0.1:{port}",
        ],
        stderr=subprocess.DEVNULL,
    )

    async def talk():
        async with aiohttp.ClientSession() as s:
            bad = await s.ws_connect(f"http://127.0.0.1:{port}/ws")
            good = await s.ws_connect(f"http://127.0.0.1:{port}/ws")
            first = json.loads((await good.receive(timeout=5)).data)
            for junk in ('{"type": "put", "key": "hoid/s1/estimate"}', "not json", "\x00" * 100):
                await bad.send_str(junk)
            await bad.send_bytes(b"\xff" * 1000)
            await bad.send_str("x" * 200_000)  # beyond the 64 KiB limit: that socket is closed
            frames = 0
            end = time.monotonic() + 3
            while time.monotonic() < end:
                m = await good.receive(timeout=5)
                if m.type == aiohttp.WSMsgType.TEXT and json.loads(m.data)["type"] == "frame":
                    frames += 1
            closed = False
            end = time.monotonic() + 5
            while time.monotonic() < end and not closed:  # frames queued before the close first
                m = await bad.receive(timeout=5)
                closed = m.type in (
                    aiohttp.WSMsgType.CLOSE,
                    aiohttp.WSMsgType.CLOSED,
                    aiohttp.WSMsgType.CLOSING,
                    aiohttp.WSMsgType.ERROR,
                )
            return first["type"], frames, closed

    try:
        assert wait_port("127.0.0.1", port, 20)
        kind, frames, closed = asyncio.run(talk())
        assert kind == "snapshot" and frames >= 40 and closed  # 25 frames/s for 3 s
        st, body, _ = _get(f"http://127.0.0.1:{port}/api/state")
        assert st == 200 and p.poll() is None
        assert json.loads(body)["rejected"] == {}  # nothing from a browser reached the views
    finally:
        p.send_signal(signal.SIGINT)
        p.wait(15)


def test_replay_streams_in_receive_order_on_the_runs_clock(tmp_path):
    """The replay reads the file as it plays (no list of its entries): entries out of receive
    order within the reorder buffer come out in order, loop samples at their t, a second run
    1 s after the first, an unreadable line counted, a line without rx left out."""
    from hoid_fsim.station.server import ReplaySource

    rng = np.random.default_rng(3)
    rows = []
    for run, n in (("r1", 300), ("r2", 200)):
        for i in range(n):
            rows.append(
                {
                    "rx": 1000.0 + len(rows) * 0.01,
                    "key": "hoid/s1/loop",
                    "msg": json.loads(_loop(run, i, 0.1)),
                }
            )
    order = np.arange(len(rows)) + rng.integers(0, 50, len(rows))  # each a few places off
    shuffled = [rows[k] for k in np.argsort(order, kind="stable")]
    path = tmp_path / "bus.jsonl"
    with open(path, "w") as f:
        f.write(json.dumps({"hoid_recording": 1, "station": "s1"}) + "\n")
        f.write('{"rx": 1, "key": "hoid/s1/lo\n')  # a line cut by a crash
        f.write(json.dumps({"key": "hoid/s1/loop", "msg": {}}) + "\n")  # no rx: not played
        for r in shuffled:
            f.write(json.dumps(r) + "\n")
    src = ReplaySource(Views(), path, speed=100.0)
    try:
        assert src.done.wait(20) and src.played == len(rows)  # its own thread played the file
        src.REORDER = 64  # then read it again here, with a buffer just larger than the disorder
        got = list(src.timed())
        assert [e["rx"] for e, _ in got] == [r["rx"] for r in rows]
        clocks = np.array([c for _, c in got])
        assert np.all(np.diff(clocks) >= 0)
        np.testing.assert_allclose(clocks[299], 2.99, atol=1e-9)  # r1's last sample: t = 2.99
        np.testing.assert_allclose(clocks[300] - clocks[299], 1.0, atol=1e-9)  # r2 starts 1 s on
        assert src.skipped == 1 and src.station == "s1"
    finally:
        src.close()
    with pytest.raises(ValueError, match="not a hoid-fsim recorder file"):
        bad = tmp_path / "other.jsonl"
        bad.write_text('{"a": 1}\n')
        ReplaySource(Views(), bad)


def test_a_replay_whose_file_goes_away_ends_and_says_why(tmp_path):
    from hoid_fsim.station.server import ReplaySource

    path = tmp_path / "bus.jsonl"
    rows = [
        {"rx": 1.0 + i * 0.01, "key": "hoid/s1/loop", "msg": json.loads(_loop("r1", i, 0.1))}
        for i in range(50)
    ]
    path.write_text("\n".join(json.dumps(r) for r in [{"hoid_recording": 1, "station": "s1"}, *rows]) + "\n")
    src = ReplaySource(Views(), path, speed=100.0, loop=True)
    try:
        assert src.done.wait(10)  # the first pass
        path.unlink()  # then the file is gone before the next one
        end = time.monotonic() + 10
        while src.error is None and time.monotonic() < end:
            time.sleep(0.05)
        assert src.error is not None and "FileNotFoundError" in src.error
        src._t.join(5)
        assert not src._t.is_alive()  # the replay ended
    finally:
        src.close()
