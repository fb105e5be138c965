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
DEFAULT_VARIANT = "paper"
#: seeds the ``paper`` variant's mechanisms were calibrated on (never report on them)
CALIBRATION_SEEDS = tuple(range(1001, 1011))
#: default seeds of ``hoid-fsim benchmark``: used by no tuning and no calibration
BENCHMARK_SEEDS = (301, 302, 303)
