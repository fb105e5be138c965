"""zenoh sessions for the nodes: safe defaults, a config file, or the CLI's ``--connect``.

Default profile: the hub is a router listening on ``tcp/127.0.0.1:7447`` only; every other node
is a client connecting to it; multicast scouting is off everywhere (nothing leaves loopback
unless a config file says so). A config file (``--config``, zenoh's JSON5 format, e.g. the secure
profile written by ``hoid-fsim secure-profile``) replaces these defaults; ``--connect`` /
``--listen`` given on the command line still override its endpoints.

Which hub a client joins without ``--connect`` or ``--config``: the hub of a running
``hoid-fsim stack`` (which listens on a free port and announces it in :func:`hub_file`), else
``tcp/127.0.0.1:7447``. So ``hoid-fsim status`` and ``hoid-fsim bridge`` find a stack's hub
with no port copied by hand.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: [s] how long a client waits for its hub when it opens a session (it reconnects by itself later)
CONNECT_TIMEOUT = 10.0


def hub_file() -> Path:
    """Where a running stack announces its hub: ``$HOID_FSIM_RUNTIME_DIR``, else
    ``$XDG_RUNTIME_DIR/hoid-fsim``, else ``~/.cache/hoid-fsim/run``; file ``stack-hub.json``."""
    base = os.environ.get("HOID_FSIM_RUNTIME_DIR")
    if not base:
        xdg = os.environ.get("XDG_RUNTIME_DIR")
        base = str(Path(xdg) / "hoid-fsim") if xdg else str(Path.home() / ".cache" / "hoid-fsim" / "run")
    return Path(base) / "stack-hub.json"


def announce_hub(endpoint: str, out: str | Path | None = None) -> Path | None:
    """Announce this process's hub at ``endpoint`` (a stack's); None when the folder is not
    writable (clients then need ``--connect``)."""
    f = hub_file()
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"endpoint": endpoint, "pid": os.getpid(), "out": str(out or "")}))
        tmp.replace(f)
    except OSError:
        return None
    return f


def withdraw_hub(endpoint: str) -> None:
    """Remove the announcement, if it is still this process's ``endpoint``."""
    a = announced_hub(check_alive=False)
    if a is not None and a.get("endpoint") == endpoint and a.get("pid") == os.getpid():
        hub_file().unlink(missing_ok=True)


def announced_hub(check_alive: bool = True) -> dict | None:
    """The running stack's announcement ``{endpoint, pid, out}``, or None (none, unreadable, or
    its process has gone)."""
    try:
        a = json.loads(hub_file().read_text())
        pid, ep = int(a["pid"]), str(a["endpoint"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if check_alive:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:  # alive, another user's
            pass
    return {"endpoint": ep, "pid": pid, "out": a.get("out") or ""}


def default_connect() -> tuple[list[str], str]:
    """The endpoints a client joins without ``--connect`` / ``--config``, and why."""
    a = announced_hub()
    if a is not None:
        return [a["endpoint"]], f"the hub of the running stack (pid {a['pid']}, announced in {hub_file()})"
    return [DEFAULT_ENDPOINT], "the default hub"


class BusError(RuntimeError):
    """The bus cannot be opened (bad config file, unreachable hub, ...)."""


def make_config(
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | Path | None = None,
    timeout: float = CONNECT_TIMEOUT,
):
    import zenoh

    if config_file is not None:
        p = Path(config_file)
        if not p.is_file():
            raise BusError(f"zenoh config file not found: {p}")
        try:
            cfg = zenoh.Config.from_file(str(p))
        except Exception as exc:  # zenoh raises its own error type for a bad file
            raise BusError(f"{p}: not a valid zenoh config: {exc}") from None
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        if mode == "router":
            cfg.insert_json5("listen/endpoints", json.dumps(listen or [DEFAULT_ENDPOINT]))
            cfg.insert_json5("connect/endpoints", json.dumps(connect or []))
        else:
            cfg.insert_json5("listen/endpoints", json.dumps(listen or []))
            cfg.insert_json5("connect/endpoints", json.dumps(connect or default_connect()[0]))
        if mode == "client":  # how long to wait for the hub at start (it reconnects by itself later)
            cfg.insert_json5("connect/timeout_ms", str(max(1, int(timeout * 1000))))
        return cfg
    try:
        if connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    except Exception as exc:
        raise BusError(f"cannot set endpoints: {exc}") from None
    return cfg


def open_session(mode: str = "client", connect=None, listen=None, config_file=None, timeout=CONNECT_TIMEOUT):
    """Open a zenoh session (clear :class:`BusError` on failure). ``timeout`` [s]: how long a
    client waits for its hub."""
    import zenoh

    cfg = make_config(mode, connect, listen, config_file, timeout)
    try:
        return zenoh.open(cfg)
    except Exception as exc:
        raise BusError(_open_error(mode, connect, config_file, exc)) from None


def _open_error(mode: str, connect, config_file, exc: Exception) -> str:
    """One line for a session that did not open: zenoh's reason without its Rust source path,
    and, for a client that found no hub, where it looked and why."""
    why = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc)).strip()
    if mode != "client" or "connect" not in why.lower():
        return f"cannot open a zenoh {mode} session: {why}"
    if config_file is not None:
        where = f"the hub of {config_file}"
    elif connect:
        where = ", ".join(connect)
    else:
        eps, reason = default_connect()
        where = f"{', '.join(eps)} ({reason})"
    return (
        f"no hub answered at {where}: start one ('hoid-fsim hub', or 'hoid-fsim stack SCENARIO', "
        f"which announces its own), or give --connect ENDPOINT ({why})"
    )
