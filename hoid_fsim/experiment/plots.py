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


def plot_run(res, path: Path) -> None:
    """e, u and the CE parameters of one run; pilot truth and estimates when present."""
    c = res.columns
    s = res.summary
    t = c["t"]
    M = s.get("M")
    win = s.get("window")
    est = res.extra.get("estimate_traces")
    n = 6 if est is not None else 4
    fig, axs = plt.subplots(n, 1, figsize=(11, 2.0 * n), sharex=True, constrained_layout=True)
    axs[0].plot(t, c["ft"], color="0.6", lw=0.8, label="f_t")
    axs[0].plot(t, c["y"], color="C0", lw=0.8, label="y")
    axs[0].plot(t, c["e"], color="C3", lw=0.8, label="e")
    axs[0].set_ylabel("deg")
    axs[0].legend(loc="upper right", ncol=3, fontsize=8)
    axs[0].set_title(
        f"{s['scenario']}  engine={s['engine']}  subject {s['subject']}  seed {s['seed']}  "
        f"RMS(e) = {s['rms_e']:.3f} deg"
    )
    axs[1].plot(t, c["u"], color="C2", lw=0.7)
    axs[1].set_ylabel("u [-]")
    ax = axs[2]
    if np.all(np.isnan(c["Kc"])):  # an airframe: show its events instead of CE parameters
        for ev in getattr(res.scenario, "events", ()):
            ax.axvline(ev.t, color="C1")
            ax.text(ev.t, 0.5, f"  {ev.kind} {ev.value:g}", color="C1", va="center")
        ax.set_yticks([])
        ax.set_ylabel("events")
    else:
        ax.plot(t, c["Kc"], color="C1")
        ax.set_ylabel("Kc", color="C1")
        ax2 = ax.twinx()
        ax2.plot(t, c["wc"], color="C4")
        ax2.set_ylabel("wc [rad/s]", color="C4")
    ax = axs[3]
    ax.plot(t, c["Ke_true"], color="C0", lw=1.0, label="Ke true")
    ax.plot(t, c["Kedot_true"], color="C3", lw=1.0, label="Kedot true")
    if est is not None:
        ax.plot(est["t"], est["Ke"], color="C0", lw=0.6, alpha=0.6, label="Ke est")
        ax.plot(est["t"], est["Kedot"], color="C3", lw=0.6, alpha=0.6, label="Kedot est")
        lo = np.nanpercentile(np.r_[est["Ke"], est["Kedot"]], 1)
        hi = np.nanpercentile(np.r_[est["Ke"], est["Kedot"]], 99)
        ax.set_ylim(min(lo, 0) - 0.02, hi + 0.05)
    ax.set_ylabel("gain")
    ax.legend(loc="upper left", ncol=4, fontsize=8)
    if est is not None:
        ax = axs[4]
        ax.plot(t, c["wnm_true"], color="C0", lw=1.0, label="wnm true")
        ax.plot(est["t"], est["wnm"], color="C0", lw=0.6, alpha=0.6, label="wnm est")
        ax.set_ylim(
            0, max(40, np.nanpercentile(est["wnm"], 95) * 1.1) if np.isfinite(est["wnm"]).any() else 40
        )
        ax.set_ylabel("wnm [rad/s]")
        ax3 = ax.twinx()
        ax3.plot(t, c["zeta_true"], color="C1", lw=1.0)
        ax3.plot(est["t"], est["zeta_nm"], color="C1", lw=0.6, alpha=0.6)
        z = est["zeta_nm"][np.isfinite(est["zeta_nm"])]
        ax3.set_ylim(0, max(2.0, 1.1 * np.percentile(z, 95)) if z.size else 2.0)  # show the bias
        ax3.set_ylabel("zeta_nm", color="C1")
        ax.legend(loc="upper left", fontsize=8)
        ax = axs[5]
        for name, d in res.extra.get("detector_traces", {}).items():
            ax.step(est["t"], d, where="post", lw=1.0, label=name)
        for td in (s.get("detections") or {}).values():
            if td is not None:
                ax.axvline(td, lw=0.8, ls=":", color="k")
        ax.set_ylabel("detected")
        ax.set_ylim(-0.1, 1.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", fontsize=8, ncol=4)
    for ax in axs:
        _mark(ax, M, win)
    axs[-1].set_xlabel("t [s from run start]   (grey: measurement window, dashed: M)")
    fig.savefig(path, dpi=90)
    plt.close(fig)
