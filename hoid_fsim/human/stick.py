"""The stick: one axis (pitch) and one push button, from a joystick / gamepad, or from the
mouse and keyboard when no stick is attached.

Input is event driven (SDL's JOYAXISMOTION, JOYBUTTONDOWN, MOUSEMOTION, KEYDOWN ... events),
so tests can inject events through SDL's queue exactly as a device would deliver them.

Sign convention: ``u > 0`` pitches the aircraft up (the error e = f_t - y falls). On SDL a
stick pulled back reads a positive axis 1, so the default sign is +1; the calibration measures
it ("pull back") instead of assuming it.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from ..validate import NUM, ConfigError, finite, take


class CalibrationError(ConfigError):
    """A stick calibration is invalid or its file unreadable (the message says which and why)."""


@dataclass(frozen=True)
class Calibration:
    """Raw axis value -> stick output u.

    ``centre``: the raw value at rest; ``lo`` / ``hi``: the raw extremes; ``dead``: the dead
    band as a fraction of each half range (no output inside it, then linear from 0 so that the
    output is continuous); ``sign``: +1 if a pull back gives a larger raw value; ``gain``: u at
    full deflection (stick units)."""

    centre: float = 0.0
    lo: float = -1.0
    hi: float = 1.0
    dead: float = 0.02
    sign: int = 1
    gain: float = 0.4
    axis: int = 1

    def __post_init__(self):
        for k in ("centre", "lo", "hi", "dead", "gain"):
            if not math.isfinite(getattr(self, k)):
                raise CalibrationError(f"calibration {k} must be finite")
        if not self.lo < self.centre < self.hi:
            raise CalibrationError(
                f"calibration needs lo < centre < hi, got {self.lo}, {self.centre}, {self.hi}"
            )
        if not 0.0 <= self.dead < 0.5:
            raise CalibrationError(f"dead band must be in [0, 0.5) of the half range, got {self.dead}")
        if self.sign not in (-1, 1):
            raise CalibrationError(f"sign must be +1 or -1, got {self.sign}")
        if not self.gain > 0:
            raise CalibrationError(f"gain must be > 0, got {self.gain}")

    def apply(self, raw: float) -> float:
        """u for a raw axis value (NaN / Inf reads as the centre: a glitch must not kick the
        aircraft)."""
        if not math.isfinite(raw):
            return 0.0
        half = (self.hi - self.centre) if raw >= self.centre else (self.centre - self.lo)
        x = (raw - self.centre) / half  # -1 .. 1
        x = max(-1.0, min(1.0, x))
        mag = abs(x)
        if mag <= self.dead:
            return 0.0
        x = math.copysign((mag - self.dead) / (1.0 - self.dead), x)
        return self.sign * self.gain * x

    def save(self, path: str | Path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps({"hoid_stick_calibration": 1, **asdict(self)}, indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"no calibration file at {p}") from None
        except ValueError as exc:
            raise CalibrationError(f"{p}: not JSON ({exc})") from None
        if not isinstance(d, dict) or d.pop("hoid_stick_calibration", None) != 1:
            raise CalibrationError(f"{p}: not a hoid-fsim stick calibration (version 1)")
        d = take(d, _CALIBRATION, "", str(p), CalibrationError)
        try:
            return cls(**d)
        except CalibrationError as exc:
            raise CalibrationError(f"{p}: {exc}") from None


_CALIBRATION = {
    f.name: ((int, None, f.default) if f.type in ("int", int) else (NUM, finite, f.default))
    for f in fields(Calibration)
}


class Calibrator:
    """The calibration step as a state machine fed with raw axis values and button presses.

    1. ``centre``: leave the stick at rest, press the button -> the mean raw value at rest;
    2. ``range``: move the stick to both stops, press -> the raw extremes seen;
    3. ``sign``: pull the stick fully back (nose up) and press while holding -> the sign.
    """

    STEPS = ("centre", "range", "sign")
    PROMPTS = {
        "centre": "Leave the stick at rest, then press the button",
        "range": "Move the stick to both stops, then press the button",
        "sign": "Pull the stick fully back (nose up) and press the button while holding it",
        "done": "Calibration done",
    }

    def __init__(self, axis: int = 1, dead: float = 0.02, gain: float = 0.4):
        self.axis, self.dead, self.gain = axis, dead, gain
        self.step = "centre"
        self._rest: list[float] = []
        self.centre = 0.0
        self.lo = math.inf
        self.hi = -math.inf
        self.raw = 0.0
        self.result: Calibration | None = None

    @property
    def prompt(self) -> str:
        return self.PROMPTS[self.step]

    def axis_value(self, raw: float) -> None:
        if not math.isfinite(raw):
            return
        self.raw = raw
        if self.step == "centre":
            self._rest.append(raw)
        elif self.step == "range":
            self.lo, self.hi = min(self.lo, raw), max(self.hi, raw)

    def press(self) -> None:
        if self.step == "centre":
            self.centre = sum(self._rest) / len(self._rest) if self._rest else self.raw
            self.lo = self.hi = self.centre
            self.step = "range"
        elif self.step == "range":
            span = self.hi - self.lo
            if not (self.lo < self.centre < self.hi) or span < 0.2:
                raise CalibrationError(
                    f"range too small or not around the centre (seen {self.lo:.3f} .. {self.hi:.3f}, "
                    f"centre {self.centre:.3f}): move the stick to both stops and try again"
                )
            self.step = "sign"
        elif self.step == "sign":
            d = self.raw - self.centre
            half = (self.hi - self.centre) if d > 0 else (self.centre - self.lo)
            if abs(d) < 0.5 * half:
                raise CalibrationError("the stick was not pulled back far enough to tell the sign")
            self.result = Calibration(
                self.centre, self.lo, self.hi, self.dead, 1 if d > 0 else -1, self.gain, self.axis
            )
            self.step = "done"


@dataclass
class StickInput:
    """The stick state from input events: u (after calibration) and the button.

    Sources, in order of precedence: a joystick axis (once it has moved), else the mouse's
    vertical position in the window (pulling the mouse towards you = pulling the stick back),
    plus the Up / Down arrow keys (each a half deflection while held). The push button is
    joystick button ``button``, the space bar or the left mouse button. ``take_button`` reports
    a press since the last call even if it was released in between (a short tap is never lost).
    """

    cal: Calibration
    button: int = 0
    height: int = 600
    use_mouse: bool = True
    raw: float | None = None  # last joystick axis value (None: no stick moved yet)
    mouse_y: float | None = None
    keys: int = 0  # +1 down arrow (pull), -1 up arrow (push), summed
    held: bool = False
    pressed_since: bool = False
    presses: int = 0

    def handle(self, ev) -> None:
        import pygame

        t = ev.type
        if t == pygame.JOYAXISMOTION and ev.axis == self.cal.axis:
            self.raw = float(ev.value)
        elif t == pygame.JOYBUTTONDOWN and ev.button == self.button:
            self._down()
        elif t == pygame.JOYBUTTONUP and ev.button == self.button:
            self.held = False
        elif t == pygame.MOUSEMOTION and self.use_mouse:
            self.mouse_y = float(ev.pos[1])
        elif t == pygame.MOUSEBUTTONDOWN and ev.button == 1:
            self._down()
        elif t == pygame.MOUSEBUTTONUP and ev.button == 1:
            self.held = False
        elif t == pygame.KEYDOWN:
            if ev.key == pygame.K_SPACE:
                self._down()
            elif ev.key == pygame.K_DOWN:
                self.keys += 1
            elif ev.key == pygame.K_UP:
                self.keys -= 1
        elif t == pygame.KEYUP:
            if ev.key == pygame.K_SPACE:
                self.held = False
            elif ev.key == pygame.K_DOWN:
                self.keys -= 1
            elif ev.key == pygame.K_UP:
                self.keys += 1

    def _down(self) -> None:
        if not self.held:
            self.presses += 1
        self.held = True
        self.pressed_since = True

    def u(self) -> float:
        if self.raw is not None:
            u = self.cal.apply(self.raw)
        elif self.mouse_y is not None:  # the window's centre is the rest position
            half = self.height / 2
            u = self.cal.gain * max(-1.0, min(1.0, (self.mouse_y - half) / half))
        else:
            u = 0.0
        u += 0.5 * self.cal.gain * max(-2, min(2, self.keys))
        return max(-self.cal.gain, min(self.cal.gain, u))

    def take_button(self) -> bool:
        b = self.held or self.pressed_since
        self.pressed_since = False
        return b
