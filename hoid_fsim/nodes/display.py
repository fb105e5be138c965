"""The display node: a human at the compensatory display and the stick, on the bus.

- subscribes ``hoid/S/display`` (the error e to show) and ``hoid/S/event`` (run start / end);
- draws the display (:mod:`hoid_fsim.human.render`) at ``fps`` (60 Hz, as the paper's display);
- reads the stick from SDL input events (:class:`hoid_fsim.human.stick.StickInput`) and
  publishes ``hoid/S/stick`` ``{u, button, source, presses}`` at ``rate`` (100 Hz) from its own
  thread, so the stick's rate does not depend on the frame rate;
- between runs it shows the last run's RMS(e).

The window needs a video driver; tests and headless machines use ``SDL_VIDEODRIVER=dummy`` and
inject events through SDL's queue (``hook``).
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque

from ..bus import keys
from ..bus.schema import MessageError, decode
from ..human.feedback import RunFeedback
from ..human.render import Geometry, draw
from ..human.stick import Calibration, CalibrationError, Calibrator, StickInput
from .base import Node

STALE_S = 0.5  # no display message for this long during a run: say so on the screen


class DisplayNode(Node):
    name = "display"

    def __init__(
        self,
        session,
        station: str,
        cal: Calibration = Calibration(),
        geom: Geometry = Geometry(),
        rate: float = 100.0,
        fps: float = 60.0,
        button: int = 0,
        joystick: int | None = 0,
        calibrate: Calibrator | None = None,
    ):
        super().__init__(session, station)
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        self.pg = pygame
        self.geom, self.rate, self.fps = geom, float(rate), float(fps)
        self.stick = StickInput(cal, button=button, height=geom.height)
        self.calibrator = calibrate
        self.feedback = RunFeedback()
        self.rejected: dict[str, int] = {}
        self.frames = 0
        self.calibration_error = ""
        self.sent = 0
        self.runs_done = 0
        self._ended: deque[str] = deque(maxlen=16)  # the runs whose end event came, newest last
        self.late_samples = 0  # display samples of an ended run that came after the next began
        self._lock = threading.Lock()
        self._e: float | None = None
        self._rx = 0.0  # monotonic time of the last display message
        self._in_run = False
        pygame.display.init()
        pygame.font.init()
        pygame.joystick.init()
        self.joystick = None
        if joystick is not None and pygame.joystick.get_count() > joystick:
            self.joystick = pygame.joystick.Joystick(joystick)
        self.source = "joystick" if self.joystick is not None else "mouse/keyboard"
        self.screen = pygame.display.set_mode((geom.width, geom.height))
        pygame.display.set_caption(f"hoid-fsim display - station {station}")
        self.font = pygame.font.Font(None, 30)
        self.out = self.outlet("stick", "hoid.stick")
        self._subs = [
            session.declare_subscriber(keys.key(station, "display"), self._on_display),
            session.declare_subscriber(keys.key(station, "event"), self._on_event),
        ]
        self._pub_thread = threading.Thread(target=self._publish_loop, daemon=True)
        self._pub_thread.start()
        self.announce()

    # ------------------------------------------------------------------ bus input
    def _reject(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _on_display(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), "hoid.display")
        except MessageError as exc:
            return self._reject(exc.reason)
        with self._lock:
            # the run's display and its end event travel on two keys, which the bus does not
            # order: a sample that arrives after its run's end still counts in the RMS, but
            # does not bring the finished run back on the screen
            # (one of an earlier run, after the next one started, is left out: it would restart
            # the feedback on the old run)
            if msg["run"] != self.feedback.run and msg["run"] in self._ended:
                self.late_samples += 1
                return
            late = msg["run"] == self.feedback.run and self.feedback.finished
            self.feedback.sample(msg["run"], msg["i"], float(msg["e"]))
            if late:
                return
            self._e = float(msg["e"])
            self._rx = time.monotonic()
            self._in_run = True

    def _on_event(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), "hoid.event")
        except MessageError as exc:
            return self._reject(exc.reason)
        with self._lock:
            if msg["kind"] == "start":
                self.feedback.start(
                    msg["run"], msg.get("scenario"), msg.get("i_window") or 0, msg.get("n_window")
                )
                self._in_run = True
            elif msg["kind"] == "end":
                self.feedback.end(msg["run"])
                self._ended.append(msg["run"])
                self._in_run = False
                self._e = None
                self.runs_done += 1

    # ------------------------------------------------------------------ stick output
    def _publish_loop(self) -> None:
        period = 1.0 / self.rate
        t_next = time.perf_counter()
        while not self.stop.is_set():
            with self._lock:
                u = self.stick.u() if self.calibrator is None else 0.0
                b = self.stick.take_button() if self.calibrator is None else False
                presses = self.stick.presses
            try:
                self.out.put(u=u, button=b, source=self.source, presses=presses)
                self.sent += 1
            except Exception:  # the session is closing
                if self.stop.is_set():
                    return
            t_next += period
            left = t_next - time.perf_counter()
            if left > 0:
                time.sleep(left)
            else:  # late (a stalled machine): do not burst to catch up
                t_next = time.perf_counter()

    # ------------------------------------------------------------------ window
    def lines(self) -> list[str]:
        if self.calibrator is not None:
            c = self.calibrator
            return ["Stick calibration", c.prompt, f"raw axis {c.raw:+.3f}", self.calibration_error]
        with self._lock:
            in_run, rx, rms = self._in_run, self._rx, self.feedback.rms()
            finished = self.feedback.finished
        if in_run:
            if time.monotonic() - rx > STALE_S:
                return ["No signal from the simulation"]
            return []
        if finished and rms is not None:
            return ["Run complete", f"RMS(e) = {rms:.2f} deg", "Wait for the next run"]
        return [
            "Waiting for the run to start",
            "Keep the symbol on the horizon line;",
            "press the button when the aircraft's dynamics change",
        ]

    def frame(self) -> None:
        pg = self.pg
        for ev in pg.event.get():
            if ev.type == pg.QUIT or (ev.type == pg.KEYDOWN and ev.key == pg.K_ESCAPE):
                self.stop.set()
                continue
            with self._lock:
                self.stick.handle(ev)
                if self.calibrator is not None:
                    self._calibration_event(ev)
        with self._lock:
            e = self._e if self._in_run else None
        draw(self.screen, e, self.geom, self.lines(), self.font)
        pg.display.flip()
        self.frames += 1

    def _calibration_event(self, ev) -> None:
        pg, c = self.pg, self.calibrator
        assert c is not None  # only while calibrating
        if ev.type == pg.JOYAXISMOTION and ev.axis == c.axis:
            c.axis_value(float(ev.value))
        pressed = (ev.type == pg.JOYBUTTONDOWN and ev.button == self.stick.button) or (
            ev.type == pg.KEYDOWN and ev.key == pg.K_SPACE
        )
        if pressed:
            try:
                c.press()
            except CalibrationError as exc:
                self.calibration_error = str(exc)  # shown; the same step again
            else:
                self.calibration_error = ""
            if c.step == "done" and c.result is not None:
                self.stick.cal = c.result
                self.stop.set()

    def serve(self, until: float | None = None, hook=None) -> None:
        """Draw frames until stopped (Esc, window closed, SIGINT) or ``until`` seconds; ``hook(t)``
        runs before each frame (tests inject SDL events there)."""
        t0 = time.perf_counter()
        period = 1.0 / self.fps
        nxt = t0
        while not self.stop.is_set():
            now = time.perf_counter()
            if until is not None and now - t0 >= until:
                break
            if hook is not None:
                hook(now - t0)
            self.frame()
            nxt += period
            left = nxt - time.perf_counter()
            if left > 0:
                time.sleep(left)
            else:
                nxt = time.perf_counter()

    def close(self) -> None:
        self.stop.set()
        self._pub_thread.join(1.0)
        from .base import undeclare

        undeclare(*self._subs)
        super().close()
        self.pg.display.quit()
