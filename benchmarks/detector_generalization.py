"""Benchmark (not a test; prints figures): do the detectors tuned by ``hoid-fsim experiment
--seed 0`` on its training subjects generalise to pilots they have never seen? (issue #4)

The experiment's validation split has 4 subjects (96 runs), so one run is 1 % of accuracy. Here
the frozen registry configurations (``PCUSUM``, ``CUSUM``) and the paper's MA-Kedot are scored on
whole new simulated populations (8 subjects x 24 runs per seed, other seeds than 0), with the
batch forms of the same detectors the monitor runs per sample.

    python benchmarks/detector_generalization.py [--seeds 1,2,3]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from hoid_fsim.detect import projcusum as pc
from hoid_fsim.detect.cusum import cusum_run
from hoid_fsim.detect.registry import CUSUM_DEFAULT, PCUSUM_DEFAULT
from hoid_fsim.experiment.analysis import detect_band, detection_estimates, paired_lags, score
from hoid_fsim.experiment.protocol import run_experiment


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    a = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    rows = {"PCUSUM": [], "CUSUM": [], "MA-Kedot": []}
    pairs = []
    for seed in (int(s) for s in a.seeds.split(",")):
        t0 = time.perf_counter()
        d = run_experiment(seed=seed)
        est = detection_estimates(d, PCUSUM_DEFAULT.lam)
        r = pc.projcusum_run(est, PCUSUM_DEFAULT, d.dt)
        res = {"PCUSUM": (r.t_d(), r.t_alarm())}
        c = cusum_run({"Kedot": d.est["Kedot"]}, CUSUM_DEFAULT, d.dt)
        res["CUSUM"] = (c.t_d(), c.t_alarm())
        m = detect_band(d, "MA", "Kedot", 0.012)
        res["MA-Kedot"] = (m.t_d(), m.t_alarm())
        all_runs = np.ones(d.n, bool)
        for name, (td, ta) in res.items():
            s = score(d, td, ta)
            rows[name].append(s)
            print(f"seed {seed} {name:9s} acc {s['all']['acc']:5.1f} %  TV12F {s['TV12F']['acc']:5.1f}  "
                  f"TV12S {s['TV12S']['acc']:5.1f}  TI FP {s['TI']['FP']}/{s['TI']['sum']}  FN {s['TV']['FN']}  "
                  f"onset lag {s['TV']['lag_median']}  alarm {s['TV']['alarm_latency_median']}")
        p = paired_lags(d, {"t_d": res["PCUSUM"][0], "t_alarm": res["PCUSUM"][1]},
                        {"t_d": res["MA-Kedot"][0], "t_alarm": res["MA-Kedot"][1]}, all_runs)
        pairs.append(p)
        print(f"seed {seed} paired with MA on {p['n']} runs: onset lag {p['lag_a']:.2f} vs {p['lag_b']:.2f} s, "
              f"alarm {p['alarm_a']:.2f} vs {p['alarm_b']:.2f} s  ({time.perf_counter() - t0:.0f} s)")
    print("\npooled over seeds")
    for name, ss in rows.items():
        tot = {k: sum(s["all"][k] for s in ss) for k in ("TP", "FP", "FN", "TN")}
        n = sum(tot.values())
        acc = 100 * (tot["TP"] + tot["TN"]) / n
        ti_fp = sum(s["TI"]["FP"] for s in ss)
        ti_n = sum(s["TI"]["sum"] for s in ss)
        se = 100 * np.sqrt(acc / 100 * (1 - acc / 100) / n)
        print(f"{name:9s} accuracy {acc:.1f} % +- {se:.1f} (n = {n}), TI false alarms {ti_fp}/{ti_n} "
              f"({100 * ti_fp / ti_n:.1f} %), {tot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
