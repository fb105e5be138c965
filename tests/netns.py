"""Test hosts of our own: Linux network namespaces joined by a veth bridge (iproute2), each with
its own zenoh router. Used by tests/test_multihost.py and benchmarks/bench_takeover.py.

Everything is created by :class:`Hosts` and removed by :meth:`Hosts.close`: the namespaces
``hoidN-h1 .. hoidN-hK`` and a switch namespace ``hoidN-sw`` holding the bridge, addresses
10.77.N.1 .. 10.77.N.K/24 (N from the process id, so that two runs do not collide). Nothing is
added to the machine's own network namespace.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

NODE = [sys.executable, "-P", "-m", "hoid_fsim.cli"]


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def netns_unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed"
    if os.geteuid() != 0:
        return "ip netns needs root (CAP_SYS_ADMIN)"
    name = f"hoidprobe{os.getpid()}"
    try:
        ip("netns", "add", name)
    except subprocess.CalledProcessError as exc:
        return f"ip netns add is not permitted here: {exc.stderr.strip()}"
    ip("netns", "del", name)
    return None


def router_config(me: str, peers: list[str]) -> dict:
    """The zenoh config of one host's router: listens on its own address, connects to the
    other hosts' routers (a full mesh), no multicast scouting."""
    return {
        "mode": "router",
        "listen": {"endpoints": [f"tcp/{me}:7447"]},
        "connect": {"endpoints": [f"tcp/{p}:7447" for p in peers]},
        "scouting": {"multicast": {"enabled": False}},
    }


class Hosts:
    """``k`` hosts on one switch, a zenoh router on each."""

    def __init__(self, k: int, folder: Path):
        self.tag = f"hoid{os.getpid() % 200 + 20}"
        self.net = f"10.77.{os.getpid() % 200 + 20}"
        self.folder = Path(folder)
        self.names = [f"{self.tag}-h{i + 1}" for i in range(k)]
        self.addr = [f"{self.net}.{i + 1}" for i in range(k)]
        self.sw = f"{self.tag}-sw"
        self.procs: list[subprocess.Popen] = []
        self.routers: list[subprocess.Popen] = []
        try:
            self._make()
        except BaseException:
            self.close()
            raise

    def _make(self) -> None:
        ip("netns", "add", self.sw)
        ip("-n", self.sw, "link", "add", "br0", "type", "bridge")
        ip("-n", self.sw, "link", "set", "br0", "up")
        for i, ns in enumerate(self.names):
            ip("netns", "add", ns)
            ip("-n", ns, "link", "set", "lo", "up")
            ip("link", "add", f"{self.tag}h{i + 1}", "netns", ns, "type", "veth", "peer", "name",
               f"{self.tag}p{i + 1}", "netns", self.sw)  # fmt: skip
            ip("-n", ns, "link", "set", f"{self.tag}h{i + 1}", "name", "eth0")
            ip("-n", ns, "addr", "add", f"{self.addr[i]}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            ip("-n", self.sw, "link", "set", f"{self.tag}p{i + 1}", "master", "br0")
            ip("-n", self.sw, "link", "set", f"{self.tag}p{i + 1}", "up")

    def endpoint(self, i: int) -> str:
        return f"tcp/{self.addr[i]}:7447"

    def start_routers(self) -> None:
        for i in range(len(self.names)):
            cfg = router_config(self.addr[i], [a for j, a in enumerate(self.addr) if j != i])
            path = self.folder / f"router-h{i + 1}.json5"
            path.write_text(json.dumps(cfg, indent=2) + "\n")
            self.routers.append(self.run(i, *NODE, "hub", "--config", str(path)))
        for i in range(len(self.names)):
            assert self.wait_port(i, 7447), f"router on host {i + 1} did not start"

    def run(
        self, i: int, *cmd: str, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    ) -> subprocess.Popen:
        """A process on host ``i`` (``ip netns exec`` execs it: its pid is the process's)."""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen(["ip", "netns", "exec", self.names[i], *cmd], stdout=stdout, stderr=stderr,
                             env=env, text=True)  # fmt: skip
        self.procs.append(p)
        return p

    def wait_port(self, i: int, port: int, timeout: float = 20.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            r = subprocess.run(
                ["ip", "netns", "exec", self.names[i], "ss", "-ltnH", f"sport = :{port}"],
                capture_output=True,
                text=True,
            )
            if r.stdout.strip():
                return True
            time.sleep(0.1)
        return False

    def link(self, i: int, up: bool) -> None:
        """Cut (or restore) host ``i``'s cable."""
        ip("-n", self.names[i], "link", "set", "eth0", "up" if up else "down")

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for ns in [*self.names, self.sw]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
