"""A ground-station listener with pymavlink: what QGroundControl or MAVProxy receive from the
MAVLink bridge. It prints each STATUSTEXT (the alerts; a long one's chunks joined) and, once a
second, the HO_* values (the estimates) of NAMED_VALUE_FLOAT.

    hoid-fsim stack tv12f-t5 --realtime --bridge     # the bridge sends to udp 127.0.0.1:14550
    python examples/ground_station.py
"""

import argparse
import os
import time

os.environ.setdefault("MAVLINK20", "1")  # the bridge speaks MAVLink 2
from pymavlink import mavutil  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--listen", default="udpin:127.0.0.1:14550")
ap.add_argument("--seconds", type=float, default=120.0)
a = ap.parse_args()

conn = mavutil.mavlink_connection(a.listen, dialect="common")
values: dict[str, float] = {}
parts: dict[int, list] = {}
end, shown = time.monotonic() + a.seconds, 0.0
print(f"listening on {a.listen}", flush=True)
while time.monotonic() < end:
    m = conn.recv_match(blocking=True, timeout=0.5)
    if m is None:
        continue
    if m.get_type() == "STATUSTEXT":
        if not m.id:  # one chunk
            print(f"STATUSTEXT severity {m.severity}: {m.text}", flush=True)
            continue
        parts.setdefault(m.id, []).append(m)
        if len(m.text) < 50:  # the shorter (or empty) chunk ends a long text
            text = "".join(c.text for c in sorted(parts.pop(m.id), key=lambda c: c.chunk_seq))
            print(f"STATUSTEXT severity {m.severity}: {' '.join(text.split())}", flush=True)
    elif m.get_type() == "NAMED_VALUE_FLOAT":
        values[m.name] = m.value
        if time.monotonic() > shown + 1.0 and "HO_Kedot" in values:
            shown = time.monotonic()
            print("  " + "  ".join(f"{k} {v:.4g}" for k, v in sorted(values.items())), flush=True)
conn.close()
