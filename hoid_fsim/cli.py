"""``hoid-fsim``: the command line. It only puts the subcommands together; each one lives in
:mod:`hoid_fsim.commands` (parse, call the library, print)."""

from __future__ import annotations

import argparse
import functools
import importlib
import sys

from .commands import MODULES


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends in its default unless the text already says it."""

    def _get_help_string(self, action):
        h = action.help or ""
        d = action.default
        if (
            action.option_strings
            and "default" not in h.lower()
            and not any(d is x for x in (None, False, True, argparse.SUPPRESS))
            and d not in ([], ())
        ):
            h += " (default %(default)s)"
        return h


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as v

    try:
        return v("hoid-fsim")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hoid-fsim",
        description="Online identification of a pilot's manual control and detection of adaptation. "
        "Start with 'hoid-fsim run tv12f-t5 --out out/tv12f-t5'; 'hoid-fsim COMMAND --help' for each.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = p.add_subparsers(  # type: ignore[call-overload]  # parser_class: any ArgumentParser factory
        dest="cmd",
        metavar="COMMAND",
        parser_class=functools.partial(argparse.ArgumentParser, formatter_class=HelpFormatter),
    )
    for name in MODULES:
        importlib.import_module(f".commands.{name}", __package__).add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    if a.cmd is None:  # bare ``hoid-fsim``: what there is to do
        parser.print_help(sys.stderr)
        return 2
    _stack_dumps_on_sigusr1()
    try:
        code = a.func(a)
        sys.stdout.flush()
    except BrokenPipeError:  # the reader left (``hoid-fsim run ... | head -3``): stop quietly
        return _closed_pipe()
    return code


def _closed_pipe() -> int:
    """What a closed stdout ends in: nothing more is written to it (not even at exit), and the
    status of a program stopped by SIGPIPE (128 + 13), as the shell's own tools give."""
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    return 141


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
