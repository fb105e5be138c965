"""The sim node: the scenario's forcing function and plant on the bus.

Per sample ``i`` (the same order as :func:`hoid_fsim.experiment.closedloop.loop`)::

    e = f_t[i] - y           -> hoid/S/display   {i, t, e}
    u <- hoid/S/stick        lockstep: the stick that answers display i (ref == i)
                             realtime: the latest stick when the 10 ms tick ends
    -> hoid/S/loop           {t, e, u, ft, y, Kc, wc, button, truth}
    y <- engine.step(u)

``--lockstep`` is deterministic: it waits for each answer (re-sending the display every
``retry`` seconds while it waits, so a lost message or a hub restart only pauses the run) and
gives the same numbers as ``hoid-fsim run``. ``--realtime`` keeps the wall clock, for a human.
Scenario events with their ground truth go to ``hoid/S/event``.
"""

from __future__ import annotations

import gc
import queue
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from ..bus import keys
from ..bus.schema import MessageError, decode
from ..experiment.closedloop import RunSpec, task_signals
from ..task.scenario import Scenario
from .base import Node, inbox, sleep_until


@dataclass
class SimStats:
    samples: int = 0
    sticks: int = 0
    rejected: dict = field(default_factory=dict)  # reason -> count (bad stick messages)
    stale: int = 0  # sticks answering another sample or run (lockstep)
    resent: int = 0  # displays sent again while waiting (lockstep)
    periods: list = field(default_factory=list)  # realtime: wall time between ticks [s]
    late: int = 0  # realtime: ticks that started after their deadline
    reason: str = "complete"


class SimNode(Node):
    name = "sim"

    def __init__(self, session, station: str, scenario: Scenario, engine: str | None = None,
                 realtime: bool = False, retry: float = 0.25, speed: float = 1.0):
        super().__init__(session, station)
        self.sc = scenario
        self.engine_name = engine or scenario.engine or "jsbsim"
        self.realtime, self.retry, self.speed = realtime, float(retry), float(speed)
        self.run_id = uuid.uuid4().hex[:12]
        self.stats = SimStats()
        self._q = inbox()
        self._latest = (0.0, False, None)  # realtime: (u, button, truth) held between sticks
        self._pressed = False  # realtime: a press seen since the last tick
        self.display = self.outlet("display", "hoid.display")
        self.loop_out = self.outlet("loop", "hoid.loop")
        self.event = self.outlet("event", "hoid.event")
        for o in (self.display, self.loop_out, self.event):
            o.run = self.run_id
        if realtime:  # a channel drained by the loop itself: no callback thread competing for
            # the GIL with the loop's timing (a callback at 100 Hz cost up to 5 ms of jitter)
            import zenoh

            self._sub = session.declare_subscriber(keys.key(station, "stick"),
                                                   zenoh.handlers.FifoChannel(4096))
        else:
            self._sub = session.declare_subscriber(keys.key(station, "stick"), self._on_stick)

    # ------------------------------------------------------------------ input
    def _on_stick(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), "hoid.stick")
        except MessageError as exc:
            self.stats.rejected[exc.reason] = self.stats.rejected.get(exc.reason, 0) + 1
            return
        self.stats.sticks += 1
        if self.realtime:  # the latest stick; a press shorter than a tick is kept until one sees it
            b = bool(msg.get("button", False))
            self._latest = (float(msg["u"]), b, msg.get("truth"))
            self._pressed = self._pressed or b
        else:
            self._q.put(msg)

    def _await_stick(self, i: int, send_display) -> dict | None:
        """Lockstep: the stick answering display ``i`` of this run (None when stopped)."""
        while not self.stop.is_set():
            try:
                msg = self._q.get(timeout=self.retry)
            except queue.Empty:
                self.stats.resent += 1
                send_display()
                continue
            if msg.get("ref") == i and msg.get("run") == self.run_id:
                return msg
            self.stats.stale += 1
        return None

    # ------------------------------------------------------------------ run
    def events_at(self) -> dict[int, dict]:
        """Sample index -> event fields (ground truth of the scenario's changes)."""
        sc, out = self.sc, {}
        if sc.ce is not None and sc.ce.time_varying:
            ce = sc.ce
            out[int(np.ceil(sc.M_abs / sc.dt - 1e-9))] = dict(
                kind="change", what="controlled_element", t=sc.M_abs,
                truth={"Kc1": ce.Kc1, "wc1": ce.wc1, "Kc2": ce.Kc2, "wc2": ce.wc2, "G": ce.G,
                       "M": sc.M_abs})
        for ev in sc.events:
            out.setdefault(int(np.ceil(ev.t / sc.dt - 1e-9)), dict(
                kind="change", what=ev.kind, t=float(ev.t),
                truth={"kind": ev.kind, "value": ev.value}))
        return out

    def run(self, wait_for=("pilot",), wait_timeout: float | None = None) -> dict:
        """Fly the scenario once; returns the loop's columns (t, e, u, ft, y, Kc, wc, button)."""
        from ..plant import make_engine

        sc = self.sc
        N, dt = sc.n_samples, sc.dt
        t = np.arange(N) * dt
        spec = RunSpec(sc, None)  # task signals do not depend on the subject
        f, Kc, wc = (a[0] for a in task_signals([spec], t))
        if not self.wait_for_nodes(wait_for, wait_timeout):
            raise TimeoutError(f"nodes {', '.join(wait_for)} of station {self.station} not alive")
        time.sleep(0.2)  # let the routes to the nodes just seen settle (the first put may be lost)
        eng = make_engine(self.engine_name, 1, dt, sc)
        self.announce()
        cols = {k: np.full(N, np.nan) for k in ("t", "e", "u", "ft", "y", "Kc", "wc", "button")}
        events = self.events_at()
        self.event.put(kind="start", t=0.0, scenario=sc.name, scenario_file=sc.path,
                       engine=self.engine_name, dt=dt, n_samples=N, run_in=sc.run_in,
                       i_window=sc.i_window, n_window=sc.n_window, condition=sc.condition,
                       M=sc.M_abs, mode="realtime" if self.realtime else "lockstep")
        u_arr = np.zeros(1)
        if self.realtime:  # no garbage-collector pause inside the loop (it makes few cycles)
            gc.collect()
            gc.freeze()
            gc.disable()
        t_wall0 = time.perf_counter()
        last_tick = None
        n_done = 0
        try:
            for i in range(N):
                if self.stop.is_set():
                    self.stats.reason = "stopped"
                    break
                y = float(eng.y[0])
                e = float(f[i] - y)
                if self.realtime:
                    deadline = t_wall0 + i * dt / self.speed
                    now = sleep_until(deadline)
                    if last_tick is not None:
                        self.stats.periods.append(now - last_tick)
                    if now - deadline > dt / self.speed:
                        self.stats.late += 1
                    last_tick = now
                ti = float(t[i])
                self.display.put(i=i, t=ti, e=e)
                if i in events:
                    self.event.put(**events[i])
                if self.realtime:
                    sleep_until(t_wall0 + (i + 0.9) * dt / self.speed)
                    while (sample := self._sub.try_recv()) is not None:
                        self._on_stick(sample)
                    u, held, truth = self._latest
                    button, self._pressed = held or self._pressed, False
                else:
                    msg = self._await_stick(i, lambda: self.display.put(i=i, t=ti, e=e))
                    if msg is None:
                        self.stats.reason = "stopped"
                        break
                    u, button, truth = float(msg["u"]), bool(msg.get("button", False)), msg.get("truth")
                fields = dict(t=ti, e=e, u=u, ft=float(f[i]), y=y, Kc=float(Kc[i]), wc=float(wc[i]),
                              button=button)
                if truth is not None:
                    fields["truth"] = truth
                self.loop_out.put(**fields)
                for k in ("t", "e", "u", "ft", "y", "Kc", "wc"):
                    cols[k][i] = fields[k]
                cols["button"][i] = float(button)
                u_arr[0] = u
                eng.step(u_arr, Kc[i:i + 1], wc[i:i + 1])
                n_done = i + 1
        finally:
            gc.enable()
            eng.close()
            self.stats.samples = n_done
            self.event.put(kind="end", t=n_done * dt, reason=self.stats.reason, samples=n_done)
        return {k: v[:n_done] for k, v in cols.items()}

