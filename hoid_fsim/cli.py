"""``hoid-fsim``: the command line. It only puts the subcommands together; each one lives in
:mod:`hoid_fsim.commands` (parse, call the library, print)."""

from __future__ import annotations

import argparse
import importlib
import sys

from .commands import MODULES


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hoid-fsim",
        description="Online identification of a pilot's manual control and detection of adaptation.",
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in MODULES:
        importlib.import_module(f".commands.{name}", __package__).add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    _stack_dumps_on_sigusr1()
    return a.func(a)


def _stack_dumps_on_sigusr1() -> None:
    """``kill -USR1 PID`` prints every thread's Python stack to stderr and carries on (needs no
    GIL, so it works on a node that is stuck): what to send a node that does not stop."""
    import faulthandler
    import signal

    if hasattr(signal, "SIGUSR1") and sys.stderr is not None:
        try:
            faulthandler.register(signal.SIGUSR1, all_threads=True)
        except (ValueError, OSError, RuntimeError):  # stderr has no file descriptor
            pass


if __name__ == "__main__":
    sys.exit(main())
