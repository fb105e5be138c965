"""Population variant names and the seed protocol (no numerics, cheap to import: the CLI's
argument parser reads them). The variants themselves are :data:`hoid_fsim.pilot.population.VARIANTS`.

The seed protocol keeps tuning and reporting apart:

- detectors are tuned on the simulated experiment's training seeds (what each registered one
  saw is :data:`hoid_fsim.detect.registry.TUNED_ON`);
- the ``paper`` variant was calibrated on :data:`CALIBRATION_SEEDS`;
- ``hoid-fsim benchmark`` reports on :data:`BENCHMARK_SEEDS` and refuses any seed of the two
  lists above.
"""

VARIANT_NAMES = ("clean", "paper", "high-remnant", "high-wander", "observation-remnant")
#: the sweep of pilots no detector is tuned on (:data:`hoid_fsim.pilot.population.SWEEP`): one
#: mechanism of a pilot's own variation at a time, at the edges of what is reported of people
SWEEP_NAMES = (
    "sweep-none", "sweep-ind-10-T5", "sweep-ind-20-T2", "sweep-ind-20-T10", "sweep-tog-20-T2",
    "sweep-tog-20-T10", "sweep-both-20-T5", "sweep-lapses", "sweep-rem-tau01", "sweep-rem-tau04-o2",
    "sweep-rem-05", "sweep-rem-35", "sweep-level-constant",
)  # fmt: skip
#: the sweep's training points: other values of the same mechanisms, for a threshold's tuning
SWEEP_TRAIN_NAMES = (
    "train-ind-15-T3", "train-ind-15-T8", "train-ind-18-T12", "train-tog-15-T7", "train-lapses",
    "train-rem-25-o2", "train-rem-tau05-o2", "train-obs", "train-level-constant",
)  # fmt: skip
ALL_VARIANT_NAMES = VARIANT_NAMES + SWEEP_NAMES + SWEEP_TRAIN_NAMES
DEFAULT_VARIANT = "paper"
#: seeds the ``paper`` variant's mechanisms were calibrated on (never report on them)
CALIBRATION_SEEDS = tuple(range(1001, 1011))
#: the benchmark's seeds, used by no tuning and no calibration (``hoid-fsim benchmark`` flies the
#: first by default; ``--seeds 301,302,303`` all three)
BENCHMARK_SEEDS = (301, 302, 303)
