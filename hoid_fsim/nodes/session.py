"""``hoid-fsim session PLAN.toml``: run a participant through a plan of scenario runs.

One hub, one monitor and (for a human) one display node live for the whole session; each run
gets its own recorder (``OUT/PARTICIPANT/NN-part-scenario/bus.jsonl``, ``recording.csv``,
``summary.json``) and sim (and, for a dry run, a simulated pilot). Between runs the session
pauses (Enter, or a number of seconds) and the display shows the last run's RMS(e).
``session.json`` in the participant's folder logs the plan, the order and each run's outcome;
a session started again continues after the last completed run.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

from ..human.session import Plan, PlannedRun
from .stack import Stack, endpoint_port, free_port, set_args, wait_port


def _completed(folder: Path) -> bool:
    try:
        s = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return (s.get("end") or {}).get("reason") == "complete"


def run_session(
    plan: Plan,
    out: Path,
    *,
    endpoint: str | None = None,
    no_pause: bool = False,
    display_args=(),
    log=print,
    ask=input,
) -> dict:
    root = Path(out) / plan.participant
    root.mkdir(parents=True, exist_ok=True)
    runs = plan.runs()
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    host, port = endpoint_port(endpoint)
    station = "s1"
    st = Stack(root, endpoint, station)
    state_path = root / "session.json"
    state: dict = {
        "participant": plan.participant,
        "plan": plan.source,
        "pilot": plan.pilot,
        "latin_row": plan.row,
        "realtime": plan.is_realtime,
        "order": [
            {"index": r.index, "part": r.part, "scenario": r.scenario, "folder": r.folder} for r in runs
        ],
        "runs": {},
    }
    if state_path.is_file():
        try:
            old = json.loads(state_path.read_text())
            if old.get("order") == state["order"]:
                state["runs"] = old.get("runs", {})
        except ValueError:
            pass
    todo = [r for r in runs if not _completed(root / r.folder)]
    if len(todo) < len(runs):
        log(f"session: {len(runs) - len(todo)} of {len(runs)} runs already complete in {root}; continuing")

    def save():
        state_path.write_text(json.dumps(state, indent=2) + "\n")

    def on_signal(signum, frame):
        raise KeyboardInterrupt

    prev_int = signal.signal(signal.SIGINT, on_signal)
    prev_term = signal.signal(signal.SIGTERM, on_signal)
    save()
    try:
        st.spawn("hub", "hub")
        if not wait_port(host, port):
            raise RuntimeError(f"the hub did not open {endpoint} (see {root}/logs/hub.log)")
        st.spawn("monitor", "monitor", "--detect", plan.detect, *set_args(plan.settings))
        if plan.pilot == "human":
            st.spawn("display", "display", "--station", station, *display_args)
        for k, r in enumerate(todo):
            res = _one_run(st, plan, r, root / r.folder, station, log)
            state["runs"][r.folder] = res
            save()
            rms = res.get("rms_e")
            log(
                f"session: run {r.index}/{len(runs)} ({r.part}, {r.scenario}) {res['reason']}"
                + (f", RMS(e) {rms:.2f} deg" if rms is not None else "")
            )
            if res["reason"] != "complete":
                raise RuntimeError(f"run {r.folder} did not complete ({res['reason']}); see {root}/logs")
            if k + 1 < len(todo) and not no_pause:
                nxt = todo[k + 1]
                if plan.pause == "enter":
                    ans = ask(f"next: run {nxt.index}/{len(runs)} ({nxt.part}). Enter to start, q to stop: ")
                    if ans.strip().lower().startswith("q"):
                        log("session: stopped by the experimenter; start it again to continue")
                        break
                else:
                    time.sleep(float(plan.pause))
    except KeyboardInterrupt:
        log("session: interrupted; completed runs are kept, start it again to continue")
        raise
    finally:
        st.shutdown(order=("sim", "pilot", "recorder", "display", "monitor", "hub"))
        signal.signal(signal.SIGINT, prev_int)
        signal.signal(signal.SIGTERM, prev_term)
        save()
    state["complete"] = all(_completed(root / r.folder) for r in runs)
    save()
    return state


def _one_run(st: Stack, plan: Plan, r: PlannedRun, folder: Path, station: str, log) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "bus.jsonl").unlink(missing_ok=True)
    common = ["--station", station]
    rec = st.spawn("recorder", "recorder", *common, "--out", str(folder), "--exit-on-end")
    wait = ["monitor", "recorder", "display" if plan.pilot == "human" else "pilot"]
    if plan.pilot == "simulated":
        st.spawn(
            "pilot", "pilot", r.scenario, *common, "--seed", str(plan.seed), "--subject", str(plan.subject)
        )
    args = [r.scenario, *common, "--wait-for", ",".join(wait), "--wait-timeout", "120"]
    if plan.engine:
        args += ["--engine", plan.engine]
    if plan.is_realtime:
        args += ["--realtime", "--rt-priority", str(plan.rt_priority)]
    log(f"session: run {r.index} ({r.part}): {r.scenario} -> {folder}")
    sim = st.spawn("sim", "sim", *args)
    out, _ = sim.communicate()
    try:
        stats = json.loads(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        stats = {"reason": f"sim exited with {sim.returncode}"}
    try:
        rec.wait(60)  # the recorder leaves after the end event and writes recording.csv
    except Exception:
        rec.kill()
    p = st.procs.pop("pilot", None)
    if p is not None and p.poll() is None:
        p.terminate()
        p.wait(10)
    res = {
        "reason": stats.get("reason"),
        "samples": stats.get("samples"),
        "period_ms": stats.get("period_ms"),
    }
    try:
        summ = json.loads((folder / "summary.json").read_text())
        from ..human.report import load_run

        rr = load_run(folder / "bus.jsonl")
        res.update(rms_e=rr.rms_e, pushes=rr.pushes, detections=summ.get("detections"))
    except (OSError, ValueError) as exc:
        res["reason"] = f"no recording ({exc})"
    return res
