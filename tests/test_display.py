"""The human-in-the-loop pieces: stick calibration and mapping, the display drawn offscreen
(SDL's dummy video driver) with injected joystick / keyboard / mouse events over a real zenoh
hub, the push evaluation (Tables 3-4 logic) and the session plan."""

import json
import math
import os
import time

os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ["SDL_AUDIODRIVER"] = "dummy"
os.environ["PYGAME_HIDE_SUPPORT_PROMPT"] = "1"

import numpy as np
import pygame
import pytest
from busutil import Hub, Listener, node, short_scenario, stop

from hoid_fsim.bus.session import open_session
from hoid_fsim.human.render import SYMBOL, Geometry, snapshot
from hoid_fsim.human.stick import Calibration, CalibrationError, Calibrator


# ---------------------------------------------------------------------- stick
def test_calibration_maps_centre_dead_band_sign_and_range():
    c = Calibration(centre=0.1, lo=-0.8, hi=0.9, dead=0.05, sign=-1, gain=0.4)
    assert c.apply(0.1) == 0.0
    assert c.apply(0.1 + 0.04 * 0.8) == 0.0  # inside the dead band (5 % of the upper half)
    assert c.apply(0.9) == pytest.approx(-0.4)  # full pull: -gain (sign -1)
    assert c.apply(-0.8) == pytest.approx(0.4)
    assert c.apply(5.0) == pytest.approx(-0.4)  # beyond the calibrated stop: saturates
    half = 0.1 + 0.5 * 0.8  # half way up: (0.5 - dead) / (1 - dead) of full
    assert c.apply(half) == pytest.approx(-0.4 * (0.5 - 0.05) / 0.95)
    # continuous at the edge of the dead band, monotonic
    xs = np.linspace(-1, 1, 2001)
    us = np.array([c.apply(x) for x in xs])
    assert np.all(np.diff(us) <= 1e-12)
    assert c.apply(float("nan")) == 0.0 and c.apply(float("inf")) == 0.0
    for bad in (dict(centre=1.0), dict(dead=0.6), dict(sign=0), dict(gain=-1.0), dict(lo=float("nan"))):
        with pytest.raises(CalibrationError):
            Calibration(**bad)


def test_calibration_file_round_trip_and_bad_files(tmp_path):
    c = Calibration(centre=0.02, lo=-0.95, hi=0.97, dead=0.03, sign=-1, gain=0.3)
    c.save(tmp_path / "stick.json")
    assert Calibration.load(tmp_path / "stick.json") == c
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text(json.dumps({"centre": 0}))
    for f in ("bad.json", "other.json", "missing.json"):
        with pytest.raises(CalibrationError):
            Calibration.load(tmp_path / f)


def test_calibrator_steps_and_refusals():
    c = Calibrator(axis=1, dead=0.02, gain=0.4)
    for v in (0.03, 0.05, 0.04):
        c.axis_value(v)
    c.press()
    assert c.step == "range" and c.centre == pytest.approx(0.04)
    c.axis_value(0.1)
    with pytest.raises(CalibrationError):  # not moved to both stops
        c.press()
    for v in (-0.9, 0.95, 0.2):
        c.axis_value(v)
    c.press()
    assert c.step == "sign"
    c.axis_value(0.1)
    with pytest.raises(CalibrationError):  # not pulled far enough
        c.press()
    c.axis_value(-0.85)  # this stick reads negative when pulled back
    c.press()
    r = c.result
    assert c.step == "done" and (r.lo, r.hi, r.sign) == (-0.9, 0.95, -1)
    assert r.apply(-0.9) == pytest.approx(0.4)  # full pull back -> +gain: nose up


# ---------------------------------------------------------------------- snapshot
def _symbol_rows(path):
    img = pygame.image.load(str(path))
    a = pygame.surfarray.array3d(img)  # (w, h, 3)
    mask = np.all(a == np.array(SYMBOL), axis=2)
    rows = np.nonzero(mask.any(axis=0))[0]
    return rows, mask


@pytest.mark.parametrize("e", [0.0, 1.5, -2.25, 4.0])
def test_snapshot_puts_the_symbol_e_degrees_from_the_horizon(tmp_path, e):
    g = Geometry(800, 600, px_per_deg=40.0)
    snapshot(tmp_path / "f.png", e, g)
    rows, mask = _symbol_rows(tmp_path / "f.png")
    assert rows.size, "no symbol drawn"
    # the wings are the widest rows of the symbol: their centre row is where the symbol is
    widths = mask.sum(axis=0)
    wing_rows = np.nonzero(widths >= 0.8 * widths.max())[0]
    y = wing_rows.mean()
    assert abs(y - (300 + 40.0 * e)) <= 1.0, (y, e)


def test_snapshot_clips_at_the_scale_and_cli_writes_a_png(tmp_path):
    g = Geometry(800, 600, px_per_deg=40.0, max_deg=7.0)
    snapshot(tmp_path / "big.png", 50.0, g)
    rows, _ = _symbol_rows(tmp_path / "big.png")
    assert rows.max() < 600 and abs(np.median(rows) - (300 + 280)) < 20
    p = node("display", "--snapshot", tmp_path / "cli.png", "--e", "-1", "--text", "RMS(e) = 0.70 deg")
    assert p.wait(60) == 0
    rows, _ = _symbol_rows(tmp_path / "cli.png")
    assert abs(np.median(rows) - 260) < 10
    snapshot(tmp_path / "none.png", None, g)  # between runs: no symbol
    assert _symbol_rows(tmp_path / "none.png")[0].size == 0


# ---------------------------------------------------------------------- the display node
@pytest.fixture
def hub():
    h = Hub()
    yield h
    h.stop()


def _post(kind, **kw):
    pygame.event.post(pygame.event.Event(kind, **kw))


@pytest.mark.bus
@pytest.mark.realtime
@pytest.mark.slow
def test_display_publishes_the_injected_stick_at_100_hz(hub):
    """Joystick axis and button, keyboard and mouse events go in through SDL's queue; the stick
    samples on the bus carry the calibrated u and every press, at 100 Hz."""
    from hoid_fsim.nodes.display import DisplayNode

    cal = Calibration(centre=0.0, lo=-1.0, hi=1.0, dead=0.02, sign=1, gain=0.4)
    s = open_session("client", connect=[hub.endpoint])
    lst = Listener(hub.endpoint, "hoid/d1/stick")
    d = DisplayNode(s, "d1", cal, Geometry(320, 240, 20.0), rate=100.0, fps=60.0)
    script = [  # (t [s], event)
        (0.5, (pygame.JOYAXISMOTION, dict(joy=0, instance_id=0, axis=1, value=0.5))),
        (1.0, (pygame.JOYBUTTONDOWN, dict(joy=0, instance_id=0, button=0))),
        (1.005, (pygame.JOYBUTTONUP, dict(joy=0, instance_id=0, button=0))),  # a 5 ms tap
        (1.5, (pygame.JOYAXISMOTION, dict(joy=0, instance_id=0, axis=0, value=0.9))),  # roll: ignored
        (1.6, (pygame.JOYAXISMOTION, dict(joy=0, instance_id=0, axis=1, value=-1.0))),
        (2.0, (pygame.KEYDOWN, dict(key=pygame.K_SPACE, mod=0, unicode=" ", scancode=44))),
        (2.3, (pygame.KEYUP, dict(key=pygame.K_SPACE, mod=0, unicode=" ", scancode=44))),
    ]
    stamps = {}

    def hook(t):
        while script and script[0][0] <= t:
            _, (kind, kw) = script.pop(0)
            stamps.setdefault(kind, []).append(time.time())
            _post(kind, **kw)

    try:
        t0 = time.time()
        d.serve(until=3.0, hook=hook)
        time.sleep(0.1)
    finally:
        d.close()
        s.close()
        lst.close()
    msgs = [m for _, m in lst.messages() if m.get("schema") == "hoid.stick"]
    assert d.frames > 100  # ~60 fps for 3 s
    st = np.array([m["stamp"] for m in msgs])
    u = np.array([m["u"] for m in msgs])
    b = np.array([m["button"] for m in msgs])
    period = np.diff(st) * 1e3
    print(
        f"stick: {len(msgs)} samples in 3 s, period p50 {np.median(period):.2f} ms, "
        f"p99 {np.percentile(period, 99):.2f} ms; frames {d.frames}"
    )
    in_serve = np.count_nonzero((st >= t0) & (st < t0 + 3.0))
    assert 270 <= in_serve <= 310, in_serve
    assert abs(np.median(period) - 10.0) < 1.0
    assert [m["seq"] for m in msgs] == list(range(len(msgs)))
    assert all(m["source"] == "mouse/keyboard" for m in msgs)  # no stick attached: the fallback
    before = st < stamps[pygame.JOYAXISMOTION][0]
    assert np.all(u[before] == 0.0)
    mid = (st > stamps[pygame.JOYAXISMOTION][0] + 0.05) & (st < stamps[pygame.JOYAXISMOTION][2] - 0.05)
    assert np.allclose(u[mid], cal.apply(0.5))  # the roll axis changed nothing
    late = st > stamps[pygame.JOYAXISMOTION][2] + 0.05
    assert np.allclose(u[late], -0.4)
    # the 5 ms tap is in one sample at least, within 40 ms of the press
    t_tap = stamps[pygame.JOYBUTTONDOWN][0]
    hits = st[b & (st < stamps[pygame.KEYDOWN][0])]
    assert hits.size >= 1 and 0 <= hits[0] - t_tap < 0.04
    # the space bar held 0.3 s: about 30 samples with the button
    held = b & (st >= stamps[pygame.KEYDOWN][0])
    assert 25 <= np.count_nonzero(held) <= 35
    assert msgs[-1]["presses"] == 2
    assert st[0] - t0 < 1.0


def test_display_calibration_with_injected_joystick_events(hub, tmp_path):
    from hoid_fsim.nodes.display import DisplayNode

    s = open_session("client", connect=[hub.endpoint])
    cal0 = Calibration()
    c = Calibrator(axis=1, dead=0.03, gain=0.35)
    d = DisplayNode(s, "d2", cal0, Geometry(320, 240, 20.0), calibrate=c)
    ax = lambda v: (pygame.JOYAXISMOTION, dict(joy=0, instance_id=0, axis=1, value=v))  # noqa: E731
    press = (pygame.JOYBUTTONDOWN, dict(joy=0, instance_id=0, button=0))
    script = [
        ax(0.05),
        press,
        ax(0.3),
        press,  # range not reached: refused, same step again
        ax(-0.7),
        ax(0.8),
        press,
        ax(0.75),
        press,
    ]
    script = [(0.1 + 0.1 * k, ev) for k, ev in enumerate(script)]
    errors = []

    def hook(t):
        while script and script[0][0] <= t:
            kind, kw = script.pop(0)[1]
            _post(kind, **kw)
        if d.calibration_error and d.calibration_error not in errors:
            errors.append(d.calibration_error)

    try:
        d.serve(until=5.0, hook=hook)
    finally:
        d.close()
        s.close()
    assert c.step == "done", c.step
    assert errors and "range" in errors[0]
    r = c.result
    assert (r.centre, r.lo, r.hi, r.sign, r.dead, r.gain) == (0.05, -0.7, 0.8, 1, 0.03, 0.35)
    assert d.stick.cal == r


def test_a_display_sample_after_its_runs_end_counts_but_does_not_reopen_the_run(hub):
    """The display and the end event come on two keys, which zenoh does not order: a display
    sample of a run that has ended is counted in the RMS, and the screen still says the run is
    complete, not nothing as if the run were still on."""
    from types import SimpleNamespace

    from hoid_fsim.bus.schema import encode, make
    from hoid_fsim.nodes.display import DisplayNode

    def sample(schema, **fields):
        body = encode(make(schema, 0, "r1", 1.0, **fields))
        return SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: body))

    s = open_session("client", connect=[hub.endpoint])
    d = DisplayNode(s, "d2", Calibration(gain=0.4), Geometry(320, 240, 20.0))
    try:
        d._on_event(sample("hoid.event", kind="start", scenario="x", i_window=0, n_window=None))
        for i, e in enumerate([1.0, -1.0, 2.0]):
            d._on_display(sample("hoid.display", i=i, t=i * 0.01, e=e))
        assert d.rejected == {} and d.lines() == []  # in the run: the screen shows the task only
        d._on_event(sample("hoid.event", kind="end"))
        d._on_display(sample("hoid.display", i=3, t=0.03, e=-2.0))  # crossed the end on the bus
        lines = d.lines()
        assert lines[0] == "Run complete"
        assert d.feedback.rms() == pytest.approx(math.sqrt((1 + 1 + 4 + 4) / 4))
        assert lines[1] == f"RMS(e) = {d.feedback.rms():.2f} deg"
        # the next run starts; a sample of the ended one comes after it: left out
        body = encode(make("hoid.event", 1, "r2", 1.0, kind="start", scenario="y", i_window=2, n_window=None))
        d._on_event(SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: body)))
        d._on_display(sample("hoid.display", i=4, t=0.04, e=5.0))  # run r1
        assert d.feedback.run == "r2" and d.feedback.scenario == "y" and d.feedback.i_window == 2
        assert d.feedback.e == {} and d.late_samples == 1
    finally:
        d.close()
        s.close()


@pytest.mark.bus
@pytest.mark.realtime
@pytest.mark.slow
def test_human_realtime_run_records_stick_and_push(hub, tmp_path):
    """A realtime sim, a recorder and the display node: the recording holds the injected stick
    and the push at its time; the display shows the run's RMS(e) afterwards."""
    from hoid_fsim.human.report import load_run
    from hoid_fsim.nodes.display import DisplayNode
    from hoid_fsim.recording import columns_from_log, read_log

    sc = tmp_path / "short.toml"
    sc.write_text(short_scenario())
    rec = node(
        "recorder", "--connect", hub.endpoint, "--station", "h1", "--out", tmp_path / "rec", "--exit-on-end"
    )
    sim = node(
        "sim",
        sc,
        "--connect",
        hub.endpoint,
        "--station",
        "h1",
        "--engine",
        "native",
        "--realtime",
        "--wait-for",
        "display,recorder",
        "--wait-timeout",
        "60",
    )
    s = open_session("client", connect=[hub.endpoint])
    cal = Calibration(gain=0.4)
    d = DisplayNode(s, "h1", cal, Geometry(320, 240, 20.0))
    started = {}

    def hook(t):
        fb = d.feedback
        if fb.run and "t" not in started and fb.e:
            started["t"] = t
        if "t" in started:
            tr = t - started["t"]  # ~ run time (the first display arrived)
            v = 0.5 * math.sin(2 * math.pi * 0.5 * tr)
            _post(pygame.JOYAXISMOTION, joy=0, instance_id=0, axis=1, value=v)
            if 4.5 <= tr and "push" not in started:  # half a second after M (run time 4.0 s)
                started["push"] = tr
                _post(pygame.JOYBUTTONDOWN, joy=0, instance_id=0, button=0)
            if "push" in started and tr > started["push"] + 0.2 and "up" not in started:
                started["up"] = True
                _post(pygame.JOYBUTTONUP, joy=0, instance_id=0, button=0)
        if d.runs_done:
            d.stop.set()

    try:
        d.serve(until=40.0, hook=hook)
        lines = d.lines()
        rms_shown = d.feedback.rms()
        out, _ = sim.communicate(timeout=30)
        assert rec.wait(30) == 0
    finally:
        d.close()
        s.close()
        stop(sim, rec)
    st = json.loads(out.strip().splitlines()[-1])
    assert st["reason"] == "complete" and st["samples"] == 700
    entries, bad = read_log(tmp_path / "rec" / "bus.jsonl")
    cols = columns_from_log(entries)
    u = cols["u"]
    assert np.count_nonzero(np.abs(u) > 0.05) > 400  # the injected sine reached the loop
    assert np.max(np.abs(u)) <= 0.4 * 0.5 / 1.0 + 1e-9 + 0.4 * 0.02  # |raw| <= 0.5 -> |u| <= ~0.2
    run = load_run(tmp_path / "rec" / "bus.jsonl")
    assert len(run.pushes) == 1
    t_push_run = run.pushes[0]  # run time, as the sim gives it
    assert abs(t_push_run - started["push"]) < 0.25, (t_push_run, started["push"])
    assert run.M - run.t0_window == pytest.approx(3.0) and run.pushes[0] > run.M  # M: run time
    assert rms_shown == pytest.approx(run.rms_e, rel=1e-9)
    assert lines[0] == "Run complete" and f"{run.rms_e:.2f}" in lines[1]
    print(
        f"human run: push at run time {t_push_run:.2f} s (injected ~{started['push']:.2f} s), "
        f"RMS(e) {run.rms_e:.2f} deg, tick period p99 {st['period_ms']['p99']:.2f} ms"
    )
