"""``hoid-fsim stack SCENARIO``: hub, monitor, recorder, pilot and sim as separate processes on
one machine; waits for the run, collects the monitor's status and shuts everything down (also
on Ctrl-C). Each child's log goes to ``OUT/logs/NAME.log``."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from ..bus.session import announce_hub, withdraw_hub
from ..detect.names import DEFAULT_DETECT

# -P: the current folder is not put on sys.path, so that a source checkout in it does not
# shadow the installed package (whose scenarios/ and aircraft/ are mapped in at install time)
NODE_CMD = (sys.executable, "-P", "-m", "hoid_fsim.cli")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(host: str, port: int, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def endpoint_port(ep: str) -> tuple[str, int]:
    """``tcp/127.0.0.1:7447`` -> ``('127.0.0.1', 7447)``."""
    hostport = ep.split("/", 1)[1]
    host, port = hostport.rsplit(":", 1)
    return host.strip("[]"), int(port)


class Stack:
    """Child processes of one station's run; ``start`` / ``wait`` / ``shutdown``."""

    def __init__(self, out: Path, endpoint: str, station: str = "s1", config_dir: Path | None = None):
        self.out, self.endpoint, self.station = Path(out), endpoint, station
        self.config_dir = config_dir
        self.procs: dict[str, subprocess.Popen] = {}
        (self.out / "logs").mkdir(parents=True, exist_ok=True)

    def _cmd(self, node: str, *args: str) -> list[str]:
        cmd = [*NODE_CMD, node, *args]
        if self.config_dir is not None and node != "hub":
            cmd += ["--config", str(self.config_dir / f"{node}.json5")]
        elif node != "hub":
            cmd += ["--connect", self.endpoint]
        return cmd

    def spawn(self, name: str, node: str, *args: str) -> subprocess.Popen:
        if node == "hub":
            cmd = [*NODE_CMD, "hub", *args]
            cmd += (
                ["--config", str(self.config_dir / "hub.json5")]
                if self.config_dir
                else ["--listen", self.endpoint]
            )
        else:
            cmd = self._cmd(node, *args)
        log = open(self.out / "logs" / f"{name}.log", "w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen(
            cmd, stdout=subprocess.PIPE if name == "sim" else log, stderr=log, env=env, text=True
        )
        self.procs[name] = p
        return p

    def shutdown(
        self, order=("sim", "pilot", "monitor", "bridge", "station", "recorder", "hub"), timeout: float = 10.0
    ) -> dict[str, int | None]:
        """SIGTERM each node in ``order``, SIGKILL one still running ``timeout`` s later (the
        recorder gets 120 s: it writes recording.csv from its file, about 10 s per hour)."""
        codes = {}
        for name in order:
            p = self.procs.get(name)
            if p is None:
                continue
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(max(timeout, 120.0) if name == "recorder" else timeout)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            codes[name] = p.returncode
        return codes


def query_status(endpoint: str, station: str, config=None, timeout: float = 2.0) -> dict | None:
    from ..bus import keys
    from ..bus.session import open_session

    s = open_session("client", connect=[endpoint] if config is None else None, config_file=config)
    try:
        for r in s.get(keys.status_key(station), timeout=timeout):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())
        return None
    finally:
        s.close()


def kept(out: Path) -> str:
    """What an interrupted stack leaves in ``out``, for its last line."""
    files = []
    for name, what in (("bus.jsonl", "everything the bus carried until the stop"),
                       ("recording.csv", "its samples, exported by the recorder")):  # fmt: skip
        f = out / name
        if f.is_file():
            files.append(f"{f} ({f.stat().st_size / 1e6:.1f} MB: {what})")
    logs = out / "logs"
    return (", ".join(files) or "no recording") + f"; logs in {logs}"


def set_args(settings) -> list[str]:
    """``--set`` options for a node, one per ``DETECTOR.FIELD=VALUE`` string."""
    return [x for s in settings for x in ("--set", s)]


def run_stack(
    scenario_arg: str,
    out: Path,
    *,
    seed=0,
    subject=1,
    population=None,
    engine=None,
    realtime=False,
    speed=1.0,
    block=1,
    web=None,
    station="s1",
    endpoint=None,
    detect=DEFAULT_DETECT,
    nk=None,
    lam=None,
    estimator="rls",
    settings=(),
    bridge_args=None,
    config_dir=None,
    pilot_args=(),
    log=print,
) -> dict:
    """Run one scenario over the bus; returns the summary (also written to ``out``)."""
    from .commands import export

    if config_dir is not None:  # the secure profile fixes the hub's endpoint
        hub_cfg = json.loads((Path(config_dir) / "hub.json5").read_text())
        endpoint = hub_cfg["listen"]["endpoints"][0]
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    host, port = endpoint_port(endpoint)
    st = Stack(out, endpoint, station, config_dir)
    (out / "bus.jsonl").unlink(missing_ok=True)
    prev = signal.getsignal(signal.SIGINT)

    def on_signal(signum, frame):  # Ctrl-C or a SIGTERM to the stack: stop every node
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_signal)
    prev_term = signal.signal(signal.SIGTERM, on_signal)
    t0 = time.perf_counter()
    try:
        st.spawn("hub", "hub")
        if not wait_port(host, port):
            raise RuntimeError(f"the hub did not open {endpoint} (see {out}/logs/hub.log)")
        if config_dir is None:  # status, bridge and other clients find it without --connect
            announce_hub(endpoint, out)
        common = ["--station", station]
        lam_arg = () if lam is None else ("--lam", str(lam))  # None: the estimator's own
        nk_arg = () if nk is None else ("--nk", str(nk))  # None: the paper's delay at the rate
        st.spawn(
            "monitor", "monitor", "--detect", detect, *nk_arg, *lam_arg, "--estimator", estimator,
            *set_args(settings),
        )  # fmt: skip
        st.spawn("recorder", "recorder", *common, "--out", str(out))
        pop = ("--population", population) if population else ()
        st.spawn(
            "pilot",
            "pilot",
            scenario_arg,
            *common,
            "--seed",
            str(seed),
            "--subject",
            str(subject),
            *pop,
            *pilot_args,
        )
        wait = ["pilot", "monitor", "recorder"]
        if bridge_args is not None:
            st.spawn("bridge", "bridge", *common, *bridge_args)
            wait.append("bridge")
        sim_args = [scenario_arg, *common, "--wait-for", ",".join(wait), "--wait-timeout", "120"]
        if engine:
            sim_args += ["--engine", engine]
        if realtime:
            sim_args += ["--realtime", "--speed", str(speed)]
        if block != 1:
            sim_args += ["--block", str(block)]
        if web:
            st.spawn("station", "station", "--listen", web)
            wh, _, wp = web.rpartition(":")
            if not wait_port(wh.strip("[]") or "127.0.0.1", int(wp), 20):
                raise RuntimeError(f"the station did not open {web} (see {out}/logs/station.log)")
            log(f"stack: monitoring station on http://{web}/")
        log(
            f"stack: hub on {endpoint}; hub, monitor, recorder, pilot{', bridge' if bridge_args is not None else ''} "  # noqa: E501 (one table row / message)
            f"and sim started (logs in {out / 'logs'})"
        )
        sim = st.spawn("sim", "sim", *sim_args)
        sim_out, _ = sim.communicate()
        if sim.returncode != 0:
            raise RuntimeError(f"the sim exited with {sim.returncode} (see {out}/logs/sim.log)")
        sim_stats = json.loads(sim_out.strip().splitlines()[-1])
        status = None
        end = time.monotonic() + 30
        while time.monotonic() < end:  # the monitor drains its queue
            status = query_status(
                endpoint, station, config=(config_dir / "stack.json5") if config_dir else None
            )
            if status and status.get("last_seq") == sim_stats["samples"] - 1:
                break
            time.sleep(0.2)
        time.sleep(0.3)  # the recorder receives the monitor's last estimates
    except KeyboardInterrupt:
        log("stack: interrupted, stopping every node")
        st.shutdown()
        log("stack: stopped; " + kept(out))
        raise
    finally:
        codes = st.shutdown()
        withdraw_hub(endpoint)
        signal.signal(signal.SIGINT, prev)
        signal.signal(signal.SIGTERM, prev_term)
    summary = export(out)
    summary.update(
        sim=sim_stats,
        monitor_status=status,
        exit_codes=codes,
        wall_time_s=round(time.perf_counter() - t0, 2),
        endpoint=endpoint,
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary
