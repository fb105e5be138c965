"""Figures (matplotlib, Agg backend: headless)."""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def _mark(ax, M, window):
    if M is not None:
        ax.axvline(M, color="k", lw=0.8, ls="--")
    if window is not None:
        ax.axvspan(window[0], window[1], color="0.93", zorder=0)


def _robust_limits(values, lo_q=0.5, hi_q=99.5, pad=0.08, floor=None):
    """Axis limits that hold the data but a start-up transient's extremes: the ``lo_q`` .. ``hi_q``
    percentiles, padded; ``floor`` keeps the lower limit at or below it (0 for a gain)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not v.size:
        return None
    lo, hi = np.percentile(v, [lo_q, hi_q])
    if floor is not None:
        lo = min(lo, floor)
    span = hi - lo if hi > lo else max(abs(hi), 1e-3)
    return lo - pad * span, hi + pad * span


def _clipped(ax, t, y, lim, color):
    """Samples beyond the axis limits ``lim``, drawn as small triangles on the edge they passed
    (nothing is hidden); returns how many there were."""
    y = np.asarray(y, float)
    n = 0
    for side, mask, marker in ((1, y > lim[1], "^"), (0, y < lim[0], "v")):
        if mask.any():
            k = np.flatnonzero(mask)[:: max(1, int(mask.sum()) // 400)]  # at most ~400 markers
            ax.plot(
                np.asarray(t)[k], np.full(k.size, lim[side]), marker, ms=3, color=color, alpha=0.7, ls="none"
            )
            n += int(mask.sum())
    return n


def plot_run(res, path: Path) -> None:
    """``run.png``: :func:`run_figure`, saved."""
    fig = run_figure(res)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _env(t, x, n: int = 2000):
    """``(t, x)`` for a line plot of a long trace: the min and max of each of ``n`` bins, which
    draws what the full trace draws at a figure's resolution (an hour at 100 Hz is 360000
    samples; rendering them all costs hundreds of MB). Short traces are returned as they are."""
    t, x = np.asarray(t), np.asarray(x, float)
    if x.size <= 2 * n:
        return t, x
    k = -(-x.size // n)
    pad = n * k - x.size
    xb = np.concatenate([x, np.full(pad, np.nan)]).reshape(n, k)
    tb = np.concatenate([t, np.full(pad, t[-1])]).reshape(n, k)
    with warnings.catch_warnings():  # a bin with no finite sample stays NaN (a gap in the line)
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanmin(xb, axis=1), np.nanmax(xb, axis=1)
    return np.repeat(tb[:, 0], 2), np.column_stack([lo, hi]).ravel()


def run_figure(res):
    """e, u and the vehicle of one run; the pilot's truth and estimates, and every detection of
    every detector on a lane of its own, when the monitor ran. Estimates beyond the axes (a
    start-up transient) are drawn as triangles on the edge, and counted under the x axis."""
    c = res.columns
    s = res.summary
    t = c["t"]
    M = s.get("M")
    win = s.get("window")
    est = res.extra.get("estimate_traces")
    n = 6 if est is not None else 4
    fig, axs = plt.subplots(n, 1, figsize=(11, 2.0 * n), sharex=True, constrained_layout=True)
    axs[0].plot(*_env(t, c["ft"]), color="0.6", lw=0.8, label="f_t")
    axs[0].plot(*_env(t, c["y"]), color="C0", lw=0.8, label="y")
    axs[0].plot(*_env(t, c["e"]), color="C3", lw=0.8, label="e")
    axs[0].set_ylabel("deg")
    axs[0].legend(loc="upper right", ncol=3, fontsize=8)
    model = ((s.get("estimates") or {}).get("estimator") or {}).get("name")
    axs[0].set_title(
        f"{s['scenario']}  engine={s['engine']}  subject {s['subject']}  seed {s['seed']}  "
        f"RMS(e) = {s['rms_e']:.3f} deg" + (f"  estimator {model.upper()}" if model else "")
    )
    axs[1].plot(*_env(t, c["u"]), color="C2", lw=0.7)
    axs[1].set_ylabel("u [-]")
    ax = axs[2]
    if np.all(np.isnan(c["Kc"])):  # an airframe: show its events instead of CE parameters
        for ev in getattr(res.scenario, "events", ()):
            ax.axvline(ev.t, color="C1")
            ax.text(ev.t, 0.5, f"  {ev.kind} {ev.value:g}", color="C1", va="center")
        ax.set_yticks([])
        ax.set_ylabel("events")
    else:  # one log axis: Kc (90 -> 30) and wc (6 -> 0.2 rad/s) never lie on each other
        ax.semilogy(*_env(t, c["Kc"]), color="C1", lw=1.2, label="Kc")
        ax.semilogy(*_env(t, c["wc"]), color="C4", lw=1.2, ls="--", label="wc [rad/s]")
        ax.set_ylabel("CE")
        ax.legend(loc="upper right", ncol=2, fontsize=8)
    ax = axs[3]
    ax.plot(*_env(t, c["Ke_true"]), color="C0", lw=1.0, label="Ke true")
    ax.plot(*_env(t, c["Kedot_true"]), color="C3", lw=1.0, label="Kedot true")
    note = []
    if est is not None:
        ok = np.asarray(est["status"]) == 0  # estimates with a continuous-time model
        ax.plot(*_env(est["t"], est["Ke"]), color="C0", lw=0.6, alpha=0.6, label="Ke est")
        ax.plot(*_env(est["t"], est["Kedot"]), color="C3", lw=0.6, alpha=0.6, label="Kedot est")
        lim = _robust_limits(np.r_[est["Ke"][ok], est["Kedot"][ok], c["Ke_true"], c["Kedot_true"]], floor=0.0)
        if lim is not None:
            ax.set_ylim(*lim)
            k = _clipped(ax, est["t"], est["Ke"], lim, "C0") + _clipped(ax, est["t"], est["Kedot"], lim, "C3")
            if k:
                note.append(f"gains: {k} samples beyond the axis (triangles)")
    ax.set_ylabel("gain")
    ax.legend(loc="upper left", ncol=4, fontsize=8)
    if est is not None:
        ax = axs[4]
        ax.plot(*_env(t, c["wnm_true"]), color="C0", lw=1.0, label="wnm true")
        ax.plot(*_env(est["t"], est["wnm"]), color="C0", lw=0.6, alpha=0.6, label="wnm est")
        lim = _robust_limits(np.r_[est["wnm"][ok], c["wnm_true"]], floor=0.0)
        if lim is not None:
            ax.set_ylim(*lim)
            k = _clipped(ax, est["t"], est["wnm"], lim, "C0")
            if k:
                note.append(f"wnm: {k}")
        ax.set_ylabel("wnm [rad/s]")
        ax3 = ax.twinx()
        ax3.plot(*_env(t, c["zeta_true"]), color="C1", lw=1.0, label="zeta_nm true")
        ax3.plot(*_env(est["t"], est["zeta_nm"]), color="C1", lw=0.6, alpha=0.6, label="zeta_nm est")
        lim = _robust_limits(np.r_[est["zeta_nm"][ok], c["zeta_true"]], floor=0.0)
        if lim is not None:
            ax3.set_ylim(*lim)
            k = _clipped(ax3, est["t"], est["zeta_nm"], lim, "C1")
            if k:
                note.append(f"zeta_nm: {k}")
        ax3.set_ylabel("zeta_nm", color="C1")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax3.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="upper left", ncol=4, fontsize=8)
        _lanes(axs[5], s)
    for ax in axs:
        _mark(ax, M, win)
    axs[-1].set_xlabel(
        "t [s from run start]   (grey: measurement window, dashed: M)"
        + (f"   {'; '.join(note)}" if note else "")
    )
    return fig


def _lanes(ax, s: dict) -> None:
    """One lane per detector: a bar from each detection's onset t_d (triangle) to its alarm
    t_alarm (tick), every event of a re-arming detector included, in the detector's colour."""
    events = s.get("detection_events") or {}
    names = list(events) or list(s.get("detections") or {})
    for k, name in enumerate(names):
        col = f"C{k % 10}"
        for ev in events.get(name) or []:
            td, ta = ev.get("t_d"), ev.get("t_alarm")
            if td is None or ta is None:
                continue
            ax.plot([td, ta], [k, k], color=col, lw=4, alpha=0.5, solid_capstyle="butt")
            ax.plot([td], [k], ">", color=col, ms=6)
            ax.plot([ta, ta], [k - 0.3, k + 0.3], color=col, lw=1.5)
        n_ev = len(events.get(name) or [])
        ax.text(1.005, k, f"{n_ev}", transform=ax.get_yaxis_transform(), va="center", fontsize=8, color=col)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_ylim(-0.7, max(len(names), 1) - 0.3)
    ax.set_ylabel("detections")
    ax.grid(axis="y", color="0.9")
    ax.set_title(
        "onset t_d (triangle) to alarm t_alarm (tick); number of detections at the right", fontsize=8
    )
