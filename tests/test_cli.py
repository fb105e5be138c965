"""The command line as a whole: help for every option, the version, bare ``hoid-fsim``, a closed
output pipe, the scenario list."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import pytest

from hoid_fsim.cli import build_parser
from hoid_fsim.detect.names import NAMES


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "hoid_fsim.cli", *args], capture_output=True, text=True,
                          timeout=120, **kw)  # fmt: skip


def _commands():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


@pytest.mark.parametrize("name", list(_commands()))
def test_every_argument_has_help_and_the_placeholders_agree(name):
    sp = _commands()[name]
    for a in sp._actions:
        if isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue
        what = f"{name} {'/'.join(a.option_strings) or a.dest}"
        assert a.help, f"{what} has no help"
        if a.dest == "detect":
            assert a.metavar == "NAMES" and all(n in a.help for n in NAMES), what
        if a.dest == "out" and a.option_strings:
            assert a.metavar == "DIR", what
    text = sp.format_help()
    for a in sp._actions:  # a default is shown wherever one is set
        d = a.default
        if isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue
        if a.option_strings and isinstance(d, (int, float, str)) and not isinstance(d, bool) and d != "":
            assert "default" in (a.help or "").lower() or str(d) in text, f"{name} {a.option_strings}"


def test_version_and_bare_command():
    v = cli("--version")
    assert v.returncode == 0 and v.stdout.startswith("hoid-fsim ")
    bare = cli()
    assert bare.returncode == 2 and "COMMAND" in bare.stderr and "run" in bare.stderr


def test_a_closed_output_pipe_ends_quietly():
    # the reader has gone before the first line (``... | head -3``): no traceback, status 141
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "scenarios"], stdout=w,
                           stderr=subprocess.PIPE, text=True, timeout=60)  # fmt: skip
    finally:
        os.close(w)
    assert p.returncode == 141 and "Traceback" not in p.stderr, p.stderr


def test_the_scenario_list_names_every_installed_scenario():
    from hoid_fsim.task.scenario import builtin_scenarios

    out = cli("scenarios").stdout.splitlines()
    assert sorted(line.split()[0] for line in out) == sorted(builtin_scenarios())


def test_a_cold_kernel_cache_is_noticed(tmp_path, capsys, monkeypatch):
    # an empty numba cache (a new install, an empty HOME): run says it compiles the kernels
    # instead of being silent for half a minute, until a run has compiled them
    from hoid_fsim import kernels
    from hoid_fsim.commands import common

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert kernels.cold()
    common.compile_notice()
    assert "compiling the numerical kernels once (about 30 s" in capsys.readouterr().err
    kernels.mark_compiled()
    assert not kernels.cold()
    common.compile_notice()
    assert capsys.readouterr().err == ""
    # the marker names this version's kernel sources: another version's does not count
    assert kernels.marker().name.startswith("hoid-fsim-kernels-") and len(list(tmp_path.iterdir())) == 1


@pytest.mark.parametrize(
    "args, said",
    [
        (("sim", "tv12f-t5", "--block", "0"), "--block must be 1-10000 samples, got 0"),
        (("stack", "tv12f-t5", "--block", "ten"), "--block must be a whole number of samples, got ten"),
        (("monitor", "--batch", "--drain", "5"), "--drain must be 0.001-1 s, got 5"),
    ],
)
def test_a_bad_block_or_drain_window_is_refused_before_anything_starts(args, said):
    p = cli(*args)
    assert p.returncode == 2 and said in p.stderr and "Traceback" not in p.stderr
