"""Figures (matplotlib, Agg backend: headless)."""

from __future__ import annotations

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


def _clipped(ax, env: Envelope, lim, color):
    """The parts of a trace beyond the axis limits ``lim``, drawn as small triangles on the
    edge they passed (nothing is hidden); returns how many samples (or, for a long trace, bins
    of :attr:`Envelope.k` samples) there were."""
    n = 0
    for side, mask, marker in ((1, env.hi > lim[1], "^"), (0, env.lo < lim[0], "v")):
        if mask.any():
            k = np.flatnonzero(mask)[:: max(1, int(mask.sum()) // 400)]  # at most ~400 markers
            ax.plot(env.t[k], np.full(k.size, lim[side]), marker, ms=3, color=color, alpha=0.7, ls="none")
            n += int(mask.sum())
    return n


def plot_run(res, path: Path) -> None:
    """``run.png``: :func:`run_figure`, saved."""
    fig = run_figure(res)
    fig.savefig(path, dpi=90)
    plt.close(fig)


class Envelope:
    """What a line plot of a long trace needs, filled a chunk at a time: the min and max of each
    of ``n`` bins of its ``N`` samples, which draws what the full trace draws at a figure's
    resolution (an hour at 100 Hz is 360000 samples; rendering them all costs hundreds of MB).
    A trace of at most ``2 n`` samples is kept as it is (bins of one sample)."""

    def __init__(self, N: int, n: int = 2000):
        self.N = int(N)
        self.k = 1 if N <= 2 * n else -(-N // n)  # samples per bin
        nb = N if self.k == 1 else n
        self.t = np.full(nb, np.nan)  # each bin's first time (a bin past the end: the last time)
        self.lo = np.full(nb, np.nan)
        self.hi = np.full(nb, np.nan)

    def add(self, start: int, t, x) -> None:
        """Samples ``start`` on of the trace (``x``) at times ``t``."""
        t, x = np.asarray(t, float), np.asarray(x, float)
        i = start + np.arange(x.size)
        if self.k == 1:
            self.t[i], self.lo[i], self.hi[i] = t, x, x
            return
        b = i // self.k
        first = i % self.k == 0
        self.t[b[first]] = t[first]
        if i[-1] == self.N - 1:  # bins that hold no sample start at the trace's last time
            self.t[b[-1] + 1 :] = t[-1]
        np.fmin.at(self.lo, b, x)  # fmin / fmax skip NaN: a bin of no finite sample stays NaN
        np.fmax.at(self.hi, b, x)

    def line(self):
        """``(t, x)`` to plot."""
        if self.k == 1:
            return self.t, self.lo
        return np.repeat(self.t, 2), np.column_stack([self.lo, self.hi]).ravel()

    def values(self) -> np.ndarray:
        """Every bin's extremes (finite ones), for axis limits."""
        v = np.r_[self.lo, self.hi] if self.k > 1 else self.lo
        return v[np.isfinite(v)]


#: the traces :func:`run_figure` draws (the recording's columns), and the estimates it draws
FIGURE_COLUMNS = ("ft", "y", "e", "u", "Kc", "wc", "Ke_true", "Kedot_true", "wnm_true", "zeta_true")
FIGURE_ESTIMATES = ("Ke", "Kedot", "wnm", "zeta_nm")


def envelopes(N: int, estimates: bool) -> dict[str, Envelope]:
    """The :class:`Envelope` of every trace :func:`run_figure` draws, for a flight of ``N``
    samples (an estimate twice: all of it, and ``NAME_ok``, its samples with status OK, which
    set the axis limits)."""
    names = list(FIGURE_COLUMNS)
    if estimates:
        names += [*FIGURE_ESTIMATES, *(f"{k}_ok" for k in FIGURE_ESTIMATES)]
    return {k: Envelope(N) for k in names}


def run_figure(res):
    """e, u and the vehicle of one run; the pilot's truth and estimates, and every detection of
    every detector on a lane of its own, when the monitor ran. Estimates beyond the axes (a
    start-up transient) are drawn as triangles on the edge, and counted under the x axis. Drawn
    from the run's envelopes (``res.extra["envelopes"]``, :func:`envelopes`)."""
    env = res.extra["envelopes"]
    s = res.summary
    M = s.get("M")
    win = s.get("window")
    est = "Ke" in env
    n = 6 if est else 4
    fig, axs = plt.subplots(n, 1, figsize=(11, 2.0 * n), sharex=True, constrained_layout=True)
    axs[0].plot(*env["ft"].line(), color="0.6", lw=0.8, label="f_t")
    axs[0].plot(*env["y"].line(), color="C0", lw=0.8, label="y")
    axs[0].plot(*env["e"].line(), color="C3", lw=0.8, label="e")
    axs[0].set_ylabel("deg")
    axs[0].legend(loc="upper right", ncol=3, fontsize=8)
    model = ((s.get("estimates") or {}).get("estimator") or {}).get("name")
    axs[0].set_title(
        f"{s['scenario']}  engine={s['engine']}  subject {s['subject']}  seed {s['seed']}  "
        f"RMS(e) = {s['rms_e']:.3f} deg" + (f"  estimator {model.upper()}" if model else "")
    )
    axs[1].plot(*env["u"].line(), color="C2", lw=0.7)
    axs[1].set_ylabel("u [-]")
    ax = axs[2]
    if not env["Kc"].values().size:  # an airframe: show its events instead of CE parameters
        for ev in getattr(res.scenario, "events", ()):
            ax.axvline(ev.t, color="C1")
            ax.text(ev.t, 0.5, f"  {ev.kind} {ev.value:g}", color="C1", va="center")
        ax.set_yticks([])
        ax.set_ylabel("events")
    else:  # one log axis: Kc (90 -> 30) and wc (6 -> 0.2 rad/s) never lie on each other
        ax.semilogy(*env["Kc"].line(), color="C1", lw=1.2, label="Kc")
        ax.semilogy(*env["wc"].line(), color="C4", lw=1.2, ls="--", label="wc [rad/s]")
        ax.set_ylabel("CE")
        ax.legend(loc="upper right", ncol=2, fontsize=8)
    ax = axs[3]
    ax.plot(*env["Ke_true"].line(), color="C0", lw=1.0, label="Ke true")
    ax.plot(*env["Kedot_true"].line(), color="C3", lw=1.0, label="Kedot true")
    note = []
    unit = "samples" if env["e"].k == 1 else f"stretches of {env['e'].k} samples"

    def limits(ax, names, truths, label):
        values = [env[f"{k}_ok"].values() for k in names] + [env[k].values() for k in truths]
        lim = _robust_limits(np.concatenate(values), floor=0.0)
        if lim is not None:
            ax.set_ylim(*lim)
            k = sum(_clipped(ax, env[name], lim, c) for name, c in names.items())
            if k:
                note.append(f"{label}: {k}" if note else f"{label}: {k} {unit} beyond the axis (triangles)")

    if est:
        ax.plot(*env["Ke"].line(), color="C0", lw=0.6, alpha=0.6, label="Ke est")
        ax.plot(*env["Kedot"].line(), color="C3", lw=0.6, alpha=0.6, label="Kedot est")
        limits(ax, {"Ke": "C0", "Kedot": "C3"}, ("Ke_true", "Kedot_true"), "gains")
    ax.set_ylabel("gain")
    ax.legend(loc="upper left", ncol=4, fontsize=8)
    if est:
        ax = axs[4]
        ax.plot(*env["wnm_true"].line(), color="C0", lw=1.0, label="wnm true")
        ax.plot(*env["wnm"].line(), color="C0", lw=0.6, alpha=0.6, label="wnm est")
        limits(ax, {"wnm": "C0"}, ("wnm_true",), "wnm")
        ax.set_ylabel("wnm [rad/s]")
        ax3 = ax.twinx()
        ax3.plot(*env["zeta_true"].line(), color="C1", lw=1.0, label="zeta_nm true")
        ax3.plot(*env["zeta_nm"].line(), color="C1", lw=0.6, alpha=0.6, label="zeta_nm est")
        limits(ax3, {"zeta_nm": "C1"}, ("zeta_true",), "zeta_nm")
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
