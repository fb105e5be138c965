"""A pilot-support client: what a prototype in a flight simulator does with the monitor's output.
It follows one station's adaptation alerts (raised, then settled with the pilot's parameters
before and after) and its estimates, until the run ends.

    hoid-fsim stack tv12f-t5 --realtime           # or your own simulator and a monitor node
    python examples/support_client.py --station s1

Only zenoh and JSON are needed: the messages are described by the JSON Schemas in
hoid_fsim/bus/schemas; ``open_session`` only finds the hub a running stack announced.
"""

import argparse
import json
import queue
import time

import hoid_fsim

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--station", default="s1")
ap.add_argument(
    "--connect", action="append", help="the hub (default: a running stack's, else tcp/127.0.0.1:7447)"
)
ap.add_argument("--seconds", type=float, default=300.0, help="give up after this long")
a = ap.parse_args()

inbox: queue.Queue = queue.Queue()
z = hoid_fsim.open_session(connect=a.connect)
subs = [
    z.declare_subscriber(
        f"hoid/{a.station}/{topic}", lambda s, topic=topic: inbox.put((topic, s.payload.to_bytes()))
    )
    for topic in ("alert", "estimate", "event")
]
print(f"following station {a.station}", flush=True)
end, last_est, ended = time.monotonic() + a.seconds, 0.0, None
while time.monotonic() < end and (ended is None or time.monotonic() < ended + 12.0):  # the last alert settles
    try:
        topic, payload = inbox.get(timeout=0.2)
    except queue.Empty:
        continue
    m = json.loads(payload)
    if topic == "alert":
        if m["kind"] == "adaptation":
            before, after = m.get("before") or {}, m.get("after") or {}
            num = lambda d, k: float("nan") if d.get(k) is None else d[k]  # noqa: E731
            change = ", ".join(
                f"{k} {num(before, k):.3g} -> {num(after, k):.3g}" for k in ("Ke", "Kedot") if after
            )
            print(f"[{m['t']:7.2f} s] {m['detector']} adaptation {m.get('state')}: onset {m['t_d']:.2f} s"
                  + (f"; {change}" if change else ""), flush=True)  # fmt: skip
        else:
            print(f"[{m.get('t') or 0:7.2f} s] {m['severity']}: {m['text']}", flush=True)
    elif topic == "estimate" and m["status"] == "OK" and m["t"] >= last_est + 10.0:
        last_est = m["t"]
        print(
            f"[{m['t']:7.2f} s] estimate Ke {m['Ke']:.3f} Kedot {m['Kedot']:.3f} wnm {m['wnm']:.1f}",
            flush=True,
        )
    elif topic == "event" and m["kind"] == "end":
        ended = time.monotonic()
for s in subs:
    s.undeclare()
z.close()
