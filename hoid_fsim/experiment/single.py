"""One scenario run (``hoid-fsim run``): closed loop, online monitor, summary and files."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..pilot.population import DEFAULT_VARIANT, pick_subject
from ..recording import write_columns
from ..sim.loop import RunSpec, SimResult, simulate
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
    scenario: Scenario
    loop: SimResult
    columns: dict[str, np.ndarray]
    summary: dict
    monitor: object = None
    extra: dict = field(default_factory=dict)

    def write(self, out: Path) -> list[Path]:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / "recording.csv", out / "summary.json", out / "run.png"]
        write_columns(paths[0], self.columns)
        paths[1].write_text(json.dumps(self.summary, indent=2) + "\n")
        from .plots import plot_run

        plot_run(self, paths[2])
        return paths


def run_scenario(
    scenario: Scenario,
    subject: int = 1,
    seed: int = 0,
    engine: str | None = None,
    monitor_factory=None,
    progress=None,
    variant: str = DEFAULT_VARIANT,
) -> RunResult:
    """Fly ``scenario`` with a simulated subject; deterministic from ``seed``.

    ``monitor_factory(t0, dt) -> monitor`` (:func:`hoid_fsim.monitoring.stream.monitor_factory`) builds the
    online monitor (estimator + detectors);
    it is fed every sample inside the loop, exactly as the bus monitor node would be.
    """
    engine = engine or scenario.engine or "jsbsim"
    sub = pick_subject(subject, seed, variant)
    spec = RunSpec(scenario, sub, seed=seed, rep=0)
    monitor = monitor_factory(0.0, scenario.dt, scenario.forcing.omega) if monitor_factory else None
    feed = (lambda i, e, u, y: monitor.update(float(e[0]), float(u[0]))) if monitor else None
    t0 = time.perf_counter()
    lr = simulate([spec], engine=engine, monitor=feed, progress=progress)
    wall = time.perf_counter() - t0
    cols = {"t": lr.t}
    for k in RECORDING_COLUMNS[1:]:
        cols[k] = lr[k][0]
    w = lr.window(0)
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
        "n_samples": int(lr.t.size),
        "window": [float(lr.t[w.start]), float(lr.t[w.stop - 1])],
        "rms_e": float(lr.rms_e()[0]),
        "rms_u": float(np.sqrt(np.mean(lr["u"][0, w] ** 2))),
        "remnant_fraction": {
            "target": float(lr.remnant_target[0]),
            "achieved": float(lr.remnant_achieved[0]),
        },
        "pilot": {k: (round(v, 6) if isinstance(v, float) else v) for k, v in sub.asdict().items()},
        "wall_time_s": round(wall, 3),
    }
    res = RunResult(scenario, lr, cols, summary, monitor)
    if monitor is not None and hasattr(monitor, "finish"):
        monitor.finish(res)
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
