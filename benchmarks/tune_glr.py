"""The GLR detector's threshold (not a test; prints it): one false alarm per hour of no-change
flight on the training seeds of the simulated experiment, paper population, all subjects.
Nothing else of the detector is tuned; its other settings are the stated defaults of
:class:`hoid_fsim.detect.glr.GlrConfig`. The result goes into ``GLR_DEFAULT`` in
``hoid_fsim/detect/registry.py`` (and the seeds into its ``TUNED_ON``).

    python benchmarks/tune_glr.py [--seeds 11,12,13,14,15] [--per-hour 1]
"""

from __future__ import annotations

import argparse
import warnings

from hoid_fsim.detect.glr import GlrConfig
from hoid_fsim.experiment.analysis import glr_threshold
from hoid_fsim.experiment.protocol import run_experiment


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="11,12,13,14,15")
    ap.add_argument("--per-hour", type=float, default=1.0)
    a = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    ds = [run_experiment(seed=int(s), variant="paper") for s in a.seeds.split(",")]
    h = glr_threshold(ds, GlrConfig(), a.per_hour)
    print(f"GLR threshold for {a.per_hour:g} false alarm(s) per hour on seeds {a.seeds}: h = {h:.4g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
