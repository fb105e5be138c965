"""A simulator of your own on the bus: it flies its own tracking loop and publishes each sample as
a ``hoid.loop`` message; a running monitor node (``hoid-fsim monitor``) identifies the pilot and
raises the adaptation alerts, which this script prints. This is what a flight simulator does to
use the monitor.

    hoid-fsim hub &  hoid-fsim monitor &
    python examples/own_simulator.py --station sim7

The loop here is a toy: the controlled element Kc / (s^2 + wc s) and a pilot (Ke + Kedot s) with a
0.27 s delay and a little remnant; at 40 s the vehicle turns double-integrator-like and the pilot
adapts (more lead). It publishes at ten times real time.
"""

import argparse
import json
import queue
import time
import uuid

import numpy as np

import hoid_fsim

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--station", default="sim7")
ap.add_argument(
    "--connect", action="append", help="the hub (default: a running stack's, else tcp/127.0.0.1:7447)"
)
ap.add_argument("--seconds", type=float, default=90.0)
ap.add_argument("--speed", type=float, default=10.0, help="times real time")
a = ap.parse_args()

dt, run = 0.01, uuid.uuid4().hex[:8]
w = 2 * np.pi / 81.92 * np.array([3, 5, 8, 13, 22, 34, 53])  # some of the paper's forcing lines
amp = np.array([1.186, 1.121, 0.991, 0.756, 0.447, 0.245, 0.123])
z = hoid_fsim.open_session(connect=a.connect)
pub = {k: z.declare_publisher(f"hoid/{a.station}/{k}") for k in ("loop", "event")}
alerts: queue.Queue = queue.Queue()
sub = z.declare_subscriber(f"hoid/{a.station}/alert", lambda s: alerts.put(json.loads(s.payload.to_bytes())))
seq = {"loop": 0, "event": 0}


def put(key, schema, **fields):
    msg = {"schema": schema, "version": 1, "seq": seq[key], "stamp": time.time(), "run": run, **fields}
    seq[key] += 1
    pub[key].put(json.dumps(msg))


time.sleep(1.0)  # the monitor's subscription reaches us
put("event", "hoid.event", kind="start", t=0.0, scenario="OWN-SIM", dt=dt, n_samples=int(a.seconds / dt),
    forcing_w=[float(x) for x in w])  # fmt: skip
rng = np.random.default_rng(0)
y = yd = 0.0
d = 27  # the pilot's delay in samples
e_hist = np.zeros(d + 2)
n_filt = 0.0
t0 = time.monotonic()
for i in range(int(a.seconds / dt)):
    t = i * dt
    Kc, wc, Ke, Kedot = (90.0, 6.0, 0.09, 0.036) if t < 40.0 else (30.0, 0.2, 0.07, 0.084)
    e = float(np.sum(amp * np.sin(w * t + np.arange(w.size))) - y)
    e_hist = np.r_[e_hist[1:], e]
    n_filt = 0.95 * n_filt + 0.05 * rng.normal(0.0, 0.05)  # the remnant: filtered noise
    u = Ke * e_hist[0] + Kedot * (e_hist[1] - e_hist[0]) / dt + n_filt
    put("loop", "hoid.loop", t=t, e=e, u=u, y=y, Kc=Kc, wc=wc)
    yd += dt * (Kc * u - wc * yd)  # the vehicle, one step
    y += dt * yd
    while time.monotonic() - t0 < t / a.speed:
        time.sleep(0.001)
put("event", "hoid.event", kind="end", t=a.seconds, reason="complete", samples=int(a.seconds / dt))
print(f"flew {a.seconds:g} s as station {a.station} (run {run}); the vehicle changed at 40.00 s", flush=True)
end = time.monotonic() + 15.0  # the last alert settles 10 s after it is raised
while time.monotonic() < end:
    try:
        m = alerts.get(timeout=0.5)
    except queue.Empty:
        continue
    print(f"  alert: {m['kind']} {m.get('state', '')} {m['text']}", flush=True)
sub.undeclare()
z.close()
