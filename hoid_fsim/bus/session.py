"""zenoh sessions for the nodes: safe defaults, a config file, or the CLI's ``--connect``.

Default profile: the hub is a router listening on ``tcp/127.0.0.1:7447`` only; every other node
is a client connecting to it; multicast scouting is off everywhere (nothing leaves loopback
unless a config file says so). A config file (``--config``, zenoh's JSON5 format, e.g. the secure
profile written by ``hoid-fsim secure-profile``) replaces these defaults; ``--connect`` /
``--listen`` given on the command line still override its endpoints.
"""

from __future__ import annotations

import json
from pathlib import Path

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class BusError(RuntimeError):
    """The bus cannot be opened (bad config file, unreachable hub, ...)."""


def make_config(
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | Path | None = None,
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
            cfg.insert_json5("connect/endpoints", json.dumps(connect or [DEFAULT_ENDPOINT]))
        if mode == "client":  # wait up to 10 s for the hub at start (it reconnects by itself later)
            cfg.insert_json5("connect/timeout_ms", "10000")
        return cfg
    try:
        if connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    except Exception as exc:
        raise BusError(f"cannot set endpoints: {exc}") from None
    return cfg


def open_session(mode: str = "client", connect=None, listen=None, config_file=None):
    """Open a zenoh session (clear :class:`BusError` on failure)."""
    import zenoh

    cfg = make_config(mode, connect, listen, config_file)
    try:
        return zenoh.open(cfg)
    except Exception as exc:
        raise BusError(f"cannot open a zenoh {mode} session: {exc}") from None
