"""One scenario run (``hoid-fsim run``): closed loop, online monitor, summary and files."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..params import ESTIMATED
from ..pilot.population import DEFAULT_VARIANT, pick_subject
from ..recording import ColumnWriter, write_columns
from ..sim.loop import Chunk, Prepared, RunSpec, fly
from ..task.expect import change_times
from ..task.scenario import Scenario

RECORDING_COLUMNS = (
    "t",
    "e",
    "u",
    "ft",
    "y",
    "Kc",
    "wc",
    "Ke_true",
    "Kedot_true",
    "wnm_true",
    "zeta_true",
    "tau_true",
)


@dataclass
class RunResult:
    """One run: its summary, the envelopes its figure draws, and (kept in memory: ``columns``)
    every recording column, or (streamed to ``recording``) none."""

    scenario: Scenario
    columns: dict[str, np.ndarray]
    summary: dict
    monitor: object = None
    extra: dict = field(default_factory=dict)
    recording: Path | None = None  # the recording.csv written as the run flew

    def write(self, out: Path) -> list[Path]:
        """recording.csv (unless it was written as the run flew), summary.json and run.png."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / "recording.csv", out / "summary.json", out / "run.png"]
        if self.recording is None or self.recording.resolve() != paths[0].resolve():
            if not self.columns:
                raise ValueError("this run kept no columns and wrote its recording elsewhere")
            write_columns(paths[0], self.columns)
        paths[1].write_text(json.dumps(self.summary, indent=2) + "\n")
        from .plots import plot_run

        plot_run(self, paths[2])
        return paths


def _moments(x: np.ndarray) -> tuple[int, float, float]:
    """``(n, mean, var)`` of a piece of a trace (what :func:`_var` combines)."""
    return x.size, float(x.mean()), float(x.var())


def _var(pieces: list[tuple[int, float, float]]) -> float:
    """The variance of the samples of ``pieces`` together, from each one's :func:`_moments`
    (one piece: its own ``var``)."""
    pieces = [m for m in pieces if m[0]]
    if len(pieces) == 1:
        return pieces[0][2]
    n, mean, var = (np.array(c, float) for c in zip(*pieces))
    mu = float(np.sum(n * mean) / n.sum())
    return float((np.sum(n * var) + np.sum(n * (mean - mu) ** 2)) / n.sum())


class _Flight:
    """The sink of a run's flight (:func:`~hoid_fsim.sim.loop.fly`): each chunk's recording
    columns go to ``recording.csv`` (``path``), to the figure's envelopes, to what the summary
    reads (the measurement window, the remnant's share, the monitor's :class:`TraceDigest`) and,
    with ``keep``, to memory. What it holds does not grow with the flight unless it keeps."""

    def __init__(self, sc: Scenario, p: Prepared, monitor, path: Path | None, keep: bool):
        from ..monitoring.stream import TraceDigest
        from .plots import envelopes

        self.p, self.monitor, self.keep = p, monitor, keep
        self.traced = hasattr(monitor, "drain")
        N = p.N
        self.names = list(RECORDING_COLUMNS) + (
            [f"{k}_est" for k in (*ESTIMATED, "status")] if self.traced else []
        )
        self.writer = ColumnWriter(path, self.names) if path is not None else None
        self.env = envelopes(N, self.traced)
        M = sc.M_abs
        self.digest = TraceDigest(sc.dt, windows=[(M - 20.0, M + 30.0)] if M is not None else [],
                                  keep=keep) if self.traced else None  # fmt: skip
        self.parts: list[dict] = []
        self.win = p.window  # the measurement window: RMS(e), RMS(u)
        self.e_win: list[np.ndarray] = []
        self.u_win: list[np.ndarray] = []
        self.rem: list[tuple] = []  # after the run-in, a chunk's moments: the remnant's share
        self.ref: list[tuple] = []

    def __call__(self, ch: Chunk, e, u, y) -> None:
        tr, a, b = ch.truth, ch.a, ch.a + e.shape[1]
        cols = {"t": ch.t, "e": e[0], "u": u[0], "ft": ch.f[0], "y": y[0], "Kc": ch.Kc[0], "wc": ch.wc[0],
                "Ke_true": tr.Ke[0], "Kedot_true": tr.Kedot[0], "wnm_true": tr.wnm[0],
                "zeta_true": tr.zeta_nm[0], "tau_true": tr.tau_trace(b - a)[0]}  # fmt: skip
        if self.digest is not None:  # the monitor's estimates, drained a chunk at a time
            est = self.monitor.drain()
            for k in (*ESTIMATED, "status"):
                cols[f"{k}_est"] = est[k]
            self.digest.add({**est, **{k: cols[k] for k in ("e", "Ke_true", "Kedot_true", "wnm_true",
                                                            "zeta_true", "tau_true")}})  # fmt: skip
            ok = est["status"] == 0
            for k in ("Ke", "Kedot", "wnm", "zeta_nm"):
                self.env[k].add(a, cols["t"], est[k])
                self.env[f"{k}_ok"].add(a, cols["t"], np.where(ok, est[k], np.nan))
        from .plots import FIGURE_COLUMNS

        for k in FIGURE_COLUMNS:
            self.env[k].add(a, cols["t"], cols[k])
        if self.writer is not None:
            self.writer.add(cols)
        if self.keep:
            self.parts.append(cols)
        w0, w1 = max(a, self.win.start), min(b, self.win.stop)
        if w1 > w0:
            self.e_win.append(e[0, w0 - a : w1 - a])
            self.u_win.append(u[0, w0 - a : w1 - a])
        r0 = max(a, self.win.start)  # the flight after the run-in, as the remnant gain was solved on
        if b > r0:
            Kn = tr.Kn if tr.Kn.ndim == 1 else tr.Kn[:, r0 - a :]
            self.rem.append(_moments((Kn * tr.remnant_unit[:, r0 - a :])[0]))
            ref = u if tr.observe is None or not tr.observe[0] else e
            self.ref.append(_moments(ref[0, r0 - a :]))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()

    def columns(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate([c[k] for c in self.parts]) for k in self.names} if self.parts else {}


def run_scenario(
    scenario: Scenario,
    subject: int = 1,
    seed: int = 0,
    engine: str | None = None,
    monitor_factory=None,
    progress=None,
    variant: str = DEFAULT_VARIANT,
    recording: Path | None = None,
    keep: bool = True,
) -> RunResult:
    """Fly ``scenario`` with a simulated subject; deterministic from ``seed``.

    ``monitor_factory(t0, dt) -> monitor`` (:func:`hoid_fsim.monitoring.stream.monitor_factory`) builds the
    online monitor (estimator + detectors);
    it is fed every sample inside the loop, exactly as the bus monitor node would be. The flight
    is flown a chunk at a time (:data:`~hoid_fsim.sim.loop.CHUNK`): ``recording`` is written as
    it goes, and without ``keep`` nothing per sample is held beyond the chunk being flown (the
    result then has no ``columns``: a long flight in little memory).
    """
    engine = engine or scenario.engine or "jsbsim"
    sub = pick_subject(subject, seed, variant)
    spec = RunSpec(scenario, sub, seed=seed, rep=0)
    monitor = monitor_factory(0.0, scenario.dt, scenario.forcing.omega) if monitor_factory else None
    if monitor is not None and not keep and hasattr(monitor, "forget_history"):
        monitor.forget_history()
    feed = (lambda i, e, u, y: monitor.update(float(e[0]), float(u[0]))) if monitor else None
    t0 = time.perf_counter()
    sinks: list[_Flight] = []

    def sink(ch, e, u, y):
        sinks[0](ch, e, u, y)

    def prepared(p: Prepared) -> None:
        if recording is not None:
            Path(recording).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(_Flight(scenario, p, monitor, recording, keep))

    try:
        p, pilot = fly([spec], engine=engine, monitor=feed, progress=progress, sink=sink, prepared=prepared)
    finally:
        if sinks:
            sinks[0].close()
    wall = time.perf_counter() - t0
    fl = sinks[0]
    w = p.window
    rms = lambda x: float(np.sqrt(np.mean(np.concatenate(x) ** 2)))  # noqa: E731
    summary = {
        "scenario": scenario.name,
        "scenario_file": scenario.path,
        "engine": engine,
        "seed": seed,
        "subject": sub.id,
        "population": sub.variant if sub.id else "nominal",
        "run_in": scenario.run_in,
        "M": scenario.M_abs,
        "changes": change_times(scenario),
        "duration": scenario.duration,
        "n_samples": int(p.N),
        "window": [float(w.start * p.dt), float((min(w.stop, p.N) - 1) * p.dt)],
        "rms_e": rms(fl.e_win),
        "rms_u": rms(fl.u_win),
        "remnant_fraction": {
            "target": float(p.frac[0]),
            "achieved": _var(fl.rem) / _var(fl.ref),
        },
        "pilot": {k: (round(v, 6) if isinstance(v, float) else v) for k, v in sub.asdict().items()},
        "wall_time_s": round(wall, 3),
    }
    extra: dict = {"envelopes": fl.env}
    if pilot.regressing is not None:  # the lowest gain factor the pilot backed off to
        extra["regression_lowest"] = pilot.regressing.lowest.copy()
    res = RunResult(scenario, fl.columns(), summary, monitor, extra, Path(recording) if recording else None)
    if monitor is not None and fl.digest is not None:
        monitor.finish(res, fl.digest)
    return res


def format_summary(s: dict) -> str:
    """Human-readable lines for the terminal."""
    lines = [
        f"{s['scenario']}  engine={s['engine']}  subject={s['subject']}  seed={s['seed']}",
        f"  run {s['duration']:.2f} s ({s['n_samples']} samples), run-in {s['run_in']:.1f} s"
        + (f", M = {s['M']:.2f} s" if s.get("M") is not None else ", time-invariant"),
        f"  RMS(e) = {s['rms_e']:.3f} deg   RMS(u) = {s['rms_u']:.4f}   remnant "
        f"{100 * s['remnant_fraction']['achieved']:.1f} % of var(u)",
    ]
    ar = (s.get("estimates") or {}).get("around_M")
    if ar:
        b, a = ar["before"], ar["after"]
        lines.append("  around M: median estimate (truth) 20 s before  ->  10-30 s after")
        for k in ("Ke", "Kedot"):
            f = lambda v: "-" if v is None else f"{v:.4f}"  # noqa: E731
            lines.append(f"    {k:8s} {f(b[k])} ({f(b[k + '_true'])})  ->  {f(a[k])} ({f(a[k + '_true'])})")
        lines.append(f"    RMS(e)   {b['rms_e']:.3f}  ->  {a['rms_e']:.3f} deg")
    est = s.get("estimates")
    if est:
        model = (est.get("estimator") or {}).get("name", "rls")
        lines.append(f"  {model.upper()} estimates (median over the last 20 s)  vs truth:")
        for k, v in est.get("median_last_20s", {}).items():
            tr = est.get("truth_last_20s", {}).get(k)
            shown = "        -" if v is None else f"{v:9.4f}"  # None: no usable estimate in the last 20 s
            lines.append(f"    {k:8s} {shown}" + (f"   truth {tr:9.4f}" if tr is not None else ""))
        if model == "rls":  # the paper's estimator: what a user sees first should say its limit
            lines.append("    (the paper's RLS is biased by the remnant; --estimator iv is not)")
    changed = s.get("detector_settings") or {}
    if changed:  # a user's own --set: say so next to the detections it changes
        from ..detect.registry import settable

        given = [
            f"{n}.{k}={v:g} (registered {settable(n)[k]:g})"
            for n, kv in changed.items()
            for k, v in kv.items()
        ]
        lines.append(f"  detector settings changed (--set): {', '.join(given)}")
    det = s.get("detections")
    if det is not None:
        for name, td in det.items():
            ta = s.get("alarms", {}).get(name)
            more = len((s.get("detection_events") or {}).get(name) or ()) - 1
            lines.append(
                f"  {name:14s} t_d = {'-' if td is None else f'{td:.2f} s'}"
                f"   t_alarm = {'-' if ta is None else f'{ta:.2f} s'}"
                + (f"   and {more} more (detection_events in summary.json)" if more > 0 else "")
            )
    lines.append(f"  wall time {s['wall_time_s']:.2f} s")
    return "\n".join(lines)
