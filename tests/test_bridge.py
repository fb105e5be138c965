"""The MAVLink bridge: real pymavlink datagrams on loopback, signing, tlog, and MAVProxy."""

import hashlib
import shutil
import socket
import subprocess
import tempfile
import time

import pytest
from busutil import Hub, gain_steps, node, stop, under_signal_pressure

from hoid_fsim.bridge.mavlink import VALUE_NAMES, BridgeCore, chunks, passphrase_key, read_key_file
from hoid_fsim.bridge.node import BridgeNode, mavlink2
from hoid_fsim.bus.schema import encode, make
from hoid_fsim.bus.session import open_session
from hoid_fsim.nodes.stack import run_stack

pytestmark = pytest.mark.bus  # real zenoh sessions and node processes on 127.0.0.1


def udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def receiver(port, key=None):
    mavutil = mavlink2()
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    if key is not None:
        c.setup_signing(key, sign_outgoing=False)
    return c


def drain(conn, seconds, until=None):
    """Every message received for ``seconds`` (or until ``until(msgs)``), with arrival times."""
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.2)
        if m is not None and m.get_type() != "BAD_DATA":
            out.append((time.time(), m))
            if until and until(out):
                break
    return out


def test_chunks_and_names():
    assert chunks("short", 7) == [(b"short", 0, 0)]
    long = "x" * 120
    c = chunks(long, 9)
    assert [len(t) for t, _, _ in c] == [50, 50, 20] and {i for _, i, _ in c} == {9}
    assert [k for _, _, k in c] == [0, 1, 2]
    c = chunks("y" * 100, 3)  # an exact multiple gets an empty terminating chunk
    assert [len(t) for t, _, _ in c] == [50, 50, 0]
    # a settled alert's text: each chunk readable alone (no number cut), 50 bytes but the last
    text = "s1: LOOP adaptation #2 settled: Ke 0.0832->0.0197, Kedot 0.0361->0.0841, wnm 11.2->10.9"
    c = chunks(text, 4)
    assert [t.decode().strip() for t, _, _ in c] == [
        "s1: LOOP adaptation #2 settled: Ke 0.0832->0.0197,",
        "Kedot 0.0361->0.0841, wnm 11.2->10.9",
    ]
    assert len(c[0][0]) == 50 and len(c[-1][0]) < 50
    assert b"".join(t for t, _, _ in c).decode() == text  # joined: the text itself
    c = chunks("é" * 40, 5)  # a word longer than a chunk is cut, never inside a character
    assert b"".join(t for t, _, _ in c).decode() == "é" * 40 and all(t.decode() for t, _, _ in c)
    assert all(len(n) <= 10 for n in VALUE_NAMES.values())
    assert passphrase_key("lab secret") == hashlib.sha256(b"lab secret").digest()


def test_a_raised_adaptation_alert_can_be_sent_at_a_severity_that_pops_up():
    raised = {"kind": "adaptation", "severity": "warning", "text": "LOOP adaptation", "id": "r:LOOP:1",
              "state": "raised", "run": "r"}  # fmt: skip
    assert BridgeCore("s1").on_alert(dict(raised))[0][1]["severity"] == 4  # WARNING: listed by QGC
    core = BridgeCore("s1", adaptation="error")
    assert core.on_alert(dict(raised))[0][1]["severity"] == 3  # ERROR: QGC pops it up
    settled = {**raised, "state": "settled", "severity": "info"}
    assert core.on_alert(settled)[0][1]["severity"] == 6  # the settled one stays INFO
    with pytest.raises(ValueError, match="unknown severity"):
        BridgeCore("s1", adaptation="loud")


def test_key_file(tmp_path):
    (tmp_path / "k").write_text("  lab-secret \n")
    assert read_key_file(tmp_path / "k") == passphrase_key("lab-secret")
    (tmp_path / "s").write_text("two words\n")
    with pytest.raises(ValueError, match="one ASCII word"):
        read_key_file(tmp_path / "s")
    (tmp_path / "e").write_text("\n")
    with pytest.raises(ValueError, match="empty"):
        read_key_file(tmp_path / "e")
    with pytest.raises(ValueError, match="cannot read"):
        read_key_file(tmp_path / "missing")


def test_core_severity_and_rate():
    core = BridgeCore("s1", rate=2.0)
    ((kind, f),) = core.on_alert(
        {"kind": "adaptation", "severity": "warning", "text": "CUSUM adaptation t_d=47.75s alarm=52.31s"}
    )
    assert kind == "STATUSTEXT" and f["severity"] == 4 and f["text"].startswith(b"s1: CUSUM")
    assert core.on_alert({"kind": "stream_lost", "severity": "critical", "text": "x"})[0][1]["severity"] == 2
    assert core.due(0.0, 0) == []  # nothing before the first estimate
    core.on_estimate(
        {
            "status": "OK",
            "Ke": 0.1,
            "Kedot": None,
            "wnm": 11.0,
            "zeta_nm": 0.3,
            "tau": 0.27,
            "detectors": {"CUSUM": {"alarm": True, "stat": 50.0, "h": 100.0}},
        }
    )
    v = {f["name"]: f["value"] for _, f in core.due(10.0, 1)}
    assert v[b"HO_ok"] == 1.0 and v[b"HO_alarm"] == 1.0 and v[b"HO_cusum"] == 0.5
    assert v[b"HO_Kedot"] != v[b"HO_Kedot"]  # NaN for unknown
    assert core.due(10.2, 2) == [] and core.due(10.5, 3)  # 2 Hz


def test_the_default_detector_and_the_adaptations_of_the_run_are_shown():
    """HO_stat follows the monitor's first statistic detector (PCUSUM by default, which the
    CUSUM-only HO_cusum never showed); HO_adapt counts this run's adaptation alerts."""
    core = BridgeCore("s1", rate=2.0)
    dets = {"MA-Kedot": {"alarm": False, "center": 0.1, "delta": 0.012, "level": 0},
            "PCUSUM": {"alarm": False, "stat": 30.0, "h": 120.0},
            "CUSUM": {"alarm": False, "stat": 10.0, "h": 100.0}}  # fmt: skip
    core.on_estimate({"run": "r1", "status": "OK", "detectors": dets})
    for _ in range(2):
        core.on_alert({"run": "r1", "kind": "adaptation", "severity": "warning", "text": "x"})
    core.on_alert({"run": "r1", "kind": "stream_lost", "severity": "critical", "text": "y"})
    v = {f["name"]: f["value"] for _, f in core.due(1.0, 1)}
    assert v[b"HO_stat"] == 0.25 and v[b"HO_cusum"] == 0.1 and v[b"HO_adapt"] == 2.0
    core.on_estimate({"run": "r2", "status": "OK", "detectors": {}})  # a new run: counted anew
    v = {f["name"]: f["value"] for _, f in core.due(2.0, 2)}
    assert v[b"HO_adapt"] == 0.0 and v[b"HO_stat"] != v[b"HO_stat"]


def test_each_raised_and_settled_alert_is_sent_once_and_counted_once():
    core = BridgeCore("s1")
    raised = {"run": "r1", "kind": "adaptation", "state": "raised", "severity": "warning",
              "text": "GLR adaptation t_d=60.00s alarm=66.00s", "id": "r1:GLR:1"}  # fmt: skip
    settled = {**raised, "state": "settled", "severity": "info", "text": "GLR adaptation #1 settled"}
    sent = [core.on_alert(m) for m in (raised, raised, settled, settled, {**raised, "id": "r1:GLR:2"})]
    assert [len(x) > 0 for x in sent] == [True, False, True, False, True]
    assert sent[0][0][1]["severity"] == 4 and sent[2][0][1]["severity"] == 6  # WARNING, INFO
    assert core.values()["adapt"] == 2.0  # raised alerts of the run
    assert core.on_alert({**raised, "run": "r2"})  # a new run: its own ids


@pytest.fixture
def hub():
    h = Hub()
    yield h
    h.stop()


def _bridge(hub, port, *extra):
    # stderr to a file, not an unread pipe: zenoh's reconnect warnings while a hub is down
    # could fill a pipe's 64 KiB and block the node on a write (then it cannot even exit)
    log = tempfile.TemporaryFile(mode="w+")
    p = node(
        "bridge",
        "--connect",
        hub.endpoint,
        "--station",
        "s1",
        "--mavlink",
        f"udpout:127.0.0.1:{port}",
        "--rate",
        "10",
        *extra,
        log=log,
    )
    p.log = log
    return p


def _wait_token(session, name, timeout=20):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if [r for r in session.liveliness().get(f"hoid/s1/node/{name}", timeout=0.5) if r.ok]:
            return True
        time.sleep(0.1)
    return False


def _publish_alerts(session, n=5):
    pub = session.declare_publisher("hoid/s1/alert")
    est = session.declare_publisher("hoid/s1/estimate")
    sent = []
    for i in range(n):
        est.put(
            encode(
                make(
                    "hoid.estimate",
                    i,
                    "r",
                    sample=i,
                    t=i * 0.01,
                    status="OK",
                    Ke=0.1,
                    Kedot=0.05,
                    wnm=11.0,
                    zeta_nm=0.3,
                    tau=0.27,
                )
            )
        )
        text = f"CUSUM adaptation t_d={40 + i:.2f}s alarm={42 + i:.2f}s"
        pub.put(
            encode(
                make(
                    "hoid.alert",
                    i,
                    "r",
                    kind="adaptation",
                    severity="warning",
                    text=text,
                    detector="CUSUM",
                    t_d=40.0 + i,
                    t_alarm=42.0 + i,
                )
            )
        )
        sent.append(f"s1: {text}")
        time.sleep(0.05)
    return sent


@pytest.mark.slow
@pytest.mark.parametrize("receiver_key", ["right", "wrong", "none"])
def test_signing(hub, tmp_path, receiver_key):
    (tmp_path / "key").write_text("correct-horse-battery-staple\n")
    port = udp_port()
    rx = receiver(
        port,
        {
            "right": passphrase_key("correct-horse-battery-staple"),
            "wrong": passphrase_key("wrong passphrase"),
            "none": None,
        }[receiver_key],
    )
    br = _bridge(hub, port, "--signing-key", tmp_path / "key")
    s = open_session("client", connect=[hub.endpoint])
    try:
        assert _wait_token(s, "bridge")
        sent = _publish_alerts(s)
        msgs = drain(rx, 3.0)
    finally:
        s.close()
        stop(br)
        rx.close()
    types = {m.get_type() for _, m in msgs}
    texts = [m.text for _, m in msgs if m.get_type() == "STATUSTEXT"]
    if receiver_key == "right":
        assert {"HEARTBEAT", "STATUSTEXT", "NAMED_VALUE_FLOAT"} <= types
        assert texts == sent
        assert all(m.get_signed() for _, m in msgs)
    elif receiver_key == "wrong":
        assert msgs == []  # a receiver holding another key accepts nothing
    else:
        # no signing set up: pymavlink (like MAVProxy by default) still reads signed packets
        assert "STATUSTEXT" in types


@pytest.mark.slow
def test_stack_with_bridge_to_pymavlink_and_tlog(tmp_path):
    """A scenario run through the whole stack; the alert names the detector and its time."""
    port = udp_port()
    rx = receiver(port)
    got = []
    import threading

    done = threading.Event()

    def listen():
        while not done.is_set():
            m = rx.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() != "BAD_DATA":
                got.append((time.time(), m))

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    tlog = tmp_path / "sent.tlog"
    try:
        summ = run_stack(
            "tv12f-t5",
            tmp_path / "run",
            engine="native",
            log=lambda m: None,
            bridge_args=["--mavlink", f"udpout:127.0.0.1:{port}", "--tlog", str(tlog)],
        )
    finally:
        time.sleep(0.5)
        done.set()
        th.join()
        rx.close()
    types = {m.get_type() for _, m in got}
    assert {"HEARTBEAT", "STATUSTEXT", "NAMED_VALUE_FLOAT"} <= types
    hb = next(m for _, m in got if m.get_type() == "HEARTBEAT")
    assert hb.get_srcComponent() == 191 and hb.type == 18
    texts = _joined([m for _, m in got if m.get_type() == "STATUSTEXT"])
    for det, td in summ["detections"].items():
        assert td is not None
        assert any(t.startswith(f"s1: {det} adaptation t_d={td:.2f}s") for t in texts), (det, texts)
    names = {m.name for _, m in got if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert names == set(VALUE_NAMES.values())
    # the tlog holds every alert the bus carried
    mavutil = mavlink2()
    log = mavutil.mavlink_connection(str(tlog))
    logged = []
    while (m := log.recv_match(type="STATUSTEXT")) is not None:
        logged.append(m)
    logged = _joined(logged)
    bus_alerts = [f"s1: {a['text']}" for a in summ["alerts"]]
    words = lambda ts: [" ".join(t.split()) for t in ts]  # noqa: E731 (chunks are padded with spaces)
    assert bus_alerts and words(logged) == words(bus_alerts)
    assert texts == logged  # and every one arrived as a datagram


def _mavproxy(port: int, tmp_path):
    """A headless MAVProxy listening on ``port`` (its console on the returned process's stdout)."""
    return subprocess.Popen(
        ["mavproxy.py", f"--master=udpin:127.0.0.1:{port}", "--daemon", "--non-interactive",
         f"--state-basedir={tmp_path}", f"--logfile={tmp_path / 'mav.tlog'}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
    )  # fmt: skip


def _mavproxy_output(mp) -> str:
    """Stop MAVProxy; everything it printed."""
    mp.terminate()
    try:
        return mp.communicate(timeout=10)[0]
    except subprocess.TimeoutExpired:
        mp.kill()
        return mp.communicate()[0]


@pytest.mark.skipif(
    shutil.which("mavproxy.py") is None,
    reason="MAVProxy is not installed (pip install MAVProxy): the real ground-station test is skipped",
)
@pytest.mark.slow
def test_mavproxy_shows_the_alert(tmp_path):
    port = udp_port()
    mp = _mavproxy(port, tmp_path)
    try:
        time.sleep(2.0)
        summ = run_stack(
            "tv12f-t5",
            tmp_path / "run",
            engine="native",
            log=lambda m: None,
            bridge_args=["--mavlink", f"udpout:127.0.0.1:{port}"],
        )
        time.sleep(1.5)
    finally:
        out = _mavproxy_output(mp)
    td = summ["detections"]["CUSUM"]
    assert f"s1: CUSUM adaptation t_d={td:.2f}s" in out, out[-2000:]
    assert "Detected vehicle 1:191" in out


def _joined(msgs) -> list[str]:
    """STATUSTEXT messages -> texts, a long one's chunks (same non-zero id, chunk_seq 0, 1, ...)
    joined as a ground station does."""
    out: list[str] = []
    parts: dict[int, list] = {}
    for m in msgs:
        if not m.id:
            out.append(m.text)
            continue
        parts.setdefault(m.id, []).append(m)
        if len(m.text) < 50:  # the shorter (or empty) chunk ends the text
            ch = sorted(parts.pop(m.id), key=lambda c: c.chunk_seq)
            out.append("".join(c.text for c in ch))
    return out


def _two_change_alerts() -> list[dict]:
    """The monitor's adaptation alerts (raised and settled) of a stream whose gain steps at 40 s
    and back at 80 s, from a real StationMonitor with the re-arming GLR."""
    from hoid_fsim.monitoring.station import StationMonitor
    from hoid_fsim.monitoring.stream import monitor_factory

    st = StationMonitor("s1", monitor_factory(28, detectors=["GLR"]))
    e, u = gain_steps()
    n = e.size
    out = []
    for i in range(n):
        msg = make("hoid.loop", i, "flight", t=i * 0.01, e=float(e[i]), u=float(u[i]))
        out += [f for topic, f in st.on_loop(encode(msg), now=i * 0.01) if topic == "alert"]
    return out


@pytest.mark.skipif(
    shutil.which("mavproxy.py") is None,
    reason="MAVProxy is not installed (pip install MAVProxy): the real ground-station test is skipped",
)
@pytest.mark.slow
def test_mavproxy_shows_each_alert_of_a_flight_once(tmp_path, hub):
    """Two changes of one flight, raised and settled: MAVProxy shows each id once in each state,
    although the bus delivers every alert twice (as after a monitor restart)."""
    alerts = _two_change_alerts()
    raised = [a for a in alerts if a["state"] == "raised"]
    settled = [a for a in alerts if a["state"] == "settled"]
    assert len(raised) >= 2 and len(settled) >= 2
    port = udp_port()
    mp = _mavproxy(port, tmp_path)
    br = _bridge(hub, port)
    s = open_session("client", connect=[hub.endpoint])
    try:
        assert _wait_token(s, "bridge")
        time.sleep(2.0)  # MAVProxy up
        pub = s.declare_publisher("hoid/s1/alert")
        seq = 0
        for _ in range(2):  # the whole flight's alerts, then all again 2.5 s later (MAVProxy
            for a in alerts:  # itself hides a text repeated within 2 s)
                pub.put(encode(make("hoid.alert", seq, "flight", **a)))
                seq += 1
                time.sleep(0.05)
            time.sleep(2.5)
    finally:
        s.close()
        br.terminate()
        br.wait(10)
        out = _mavproxy_output(mp)
    for a in raised[:2] + settled[:2]:
        # MAVProxy prints each STATUSTEXT once: "AP: s1: <text>" (long texts are chunked: check
        # the first chunk)
        head = chunks(f"s1: {a['text']}", 1)[0][0].decode().strip()
        assert out.count(head) == 1, (head, out[-3000:])


class Collector:
    """Reads a pymavlink connection continuously (an unread UDP socket overflows and drops)."""

    def __init__(self, conn):
        import threading

        self.conn, self.got, self.done = conn, [], threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        while not self.done.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() != "BAD_DATA":
                self.got.append((time.time(), m))

    def since(self, t0, kind=None):
        return [m for t, m in list(self.got) if t >= t0 and (kind is None or m.get_type() == kind)]

    def close(self):
        self.done.set()
        self.th.join()
        self.conn.close()


@pytest.mark.slow
def test_bridge_survives_hub_and_monitor_restarts(hub):
    """Heartbeats go on while the hub is down; alerts published after its restart (by a new
    monitor session) still reach the ground station."""
    port = udp_port()
    rx = Collector(receiver(port))
    br = _bridge(hub, port)
    s = open_session("client", connect=[hub.endpoint])
    try:
        assert _wait_token(s, "bridge")
        _publish_alerts(s, 1)
        s.close()
        hub.kill()
        t_down = time.time()
        time.sleep(2.5)
        t_up = time.time()
        hub.start()
        s = open_session("client", connect=[hub.endpoint])  # "the monitor restarted"
        assert _wait_token(s, "bridge", 30)
        t_pub = time.time()
        sent = _publish_alerts(s, 3)
        end = time.monotonic() + 5
        while time.monotonic() < end and len(rx.since(t_pub, "STATUSTEXT")) < 3:
            time.sleep(0.05)
    finally:
        s.close()
        stop(br)
        rx.close()
    during = [m for t, m in rx.got if t_down <= t < t_up]
    assert sum(m.get_type() == "HEARTBEAT" for m in during) >= 2  # alive without the bus
    assert [m.text for m in rx.since(t_pub, "STATUSTEXT")] == sent
    # it stops on SIGTERM, never hangs until a SIGKILL: cleanly (0), or by its exit guard within
    # 6 s should a clean-up stall (3: the Python timer; 1: faulthandler's watchdog, which needs no
    # GIL). The two SIGKILLs CI saw here were not a stall in clean-up but the stop request lost in
    # a SimpleQueue wait (see test_bridge_stops_while_signals_interrupt_its_wait)
    br.log.seek(0)
    tail = br.log.read()[-3000:]
    assert br.returncode in (0, 1, 3), (br.returncode, tail)


def test_bridge_stops_while_signals_interrupt_its_wait(hub):
    """A SIGTERM can land while the bridge waits 10 ms for bus messages. With a queue whose timed
    wait goes wrong when interrupted (``queue.SimpleQueue`` before CPython 3.13), the bridge then
    never woke up again and CI had to SIGKILL it. Here signals keep interrupting that wait and
    the 50th asks the node to stop: ``serve()`` must return by itself."""
    port = udp_port()
    rx = receiver(port)
    s = open_session("client", connect=[hub.endpoint])
    br = BridgeNode(s, "s1", f"udpout:127.0.0.1:{port}")
    est = make(
        "hoid.estimate",
        0,
        "r",
        sample=0,
        t=0.0,
        status="OK",
        Ke=0.1,
        Kedot=0.05,
        wnm=11.0,
        zeta_nm=0.3,
        tau=0.27,
    )
    try:
        n, rescued, _ = under_signal_pressure(br.serve, br.stop.set, lambda: br._q.put(("estimate", est)))
    finally:
        br.close()
        s.close()
        rx.close()
    assert n >= 50
    assert not rescued, "serve() did not return after the stop request"
