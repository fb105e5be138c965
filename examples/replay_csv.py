"""Replay a recorded CSV (columns t, e, u; ft optional) through the online estimator and detectors,
as ``hoid-fsim identify`` does, from Python.

    hoid-fsim run tv12f-t5 --out out/tv12f-t5
    python examples/replay_csv.py out/tv12f-t5/recording.csv
"""

import sys

import numpy as np

import hoid_fsim
from hoid_fsim.ident.iv import forcing_frequencies

cols, dt = hoid_fsim.read_recording(sys.argv[1])
t, e, u = cols["t"], cols["e"], cols["u"]
iv = "ft" in cols  # the unbiased IV needs the forcing function's frequencies: found in ft
kw = dict(estimator="iv", freqs=forcing_frequencies(t, cols["ft"])) if iv else {}
traces, summary = hoid_fsim.identify_arrays(t, e, u, dt=dt, **kw)
print(f"{sys.argv[1]}: {t.size} samples at {1 / dt:.0f} Hz, {summary['estimator']} estimates,")
print("median of the last 20 s:")
for k, v in summary["median_last_20s"].items():
    print(f"  {k:8s} {v:.4g}" if v is not None else f"  {k:8s} -")
# the detectors read the RLS they were tuned on (computed here from e, u) or the loop itself
dets = hoid_fsim.run_on_traces(
    traces, ["LOOP-W", "CUSUM"], dt, signals=(e, u), estimator=summary["estimator"]
)
for d in dets:
    when = ", ".join(f"{ev.t_alarm:.2f} s" for ev in d.events) or "none"
    print(f"  {d.name:7s} alarms at {when}")
ok = np.asarray(traces["status"]) == 0
print(f"  {ok.mean():.0%} of the samples have a usable estimate")
