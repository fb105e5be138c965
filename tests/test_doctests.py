"""Every docstring example in the package runs and gives what it says; every module imports."""

import doctest
import importlib
import pkgutil
from pathlib import Path

import pytest

import hoid_fsim

MODULES = [m.name for m in pkgutil.walk_packages(hoid_fsim.__path__, "hoid_fsim.")]


def _source(name: str) -> str:
    spec = importlib.util.find_spec(name)
    return Path(spec.origin).read_text() if spec and spec.origin else ""


#: only the modules with examples are collected as doctest cases
WITH_EXAMPLES = [n for n in MODULES if ">>> " in _source(n)]


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    r = doctest.testmod(mod, optionflags=doctest.ELLIPSIS, report=True, verbose=False)
    assert r.attempted > 0, f"{name} has '>>> ' in its source but no example doctest finds"
    assert r.failed == 0, f"{r.failed} of {r.attempted} examples failed in {name}"


def test_every_module_imports():
    """A module no other test touches still has to import (the CLI imports most lazily)."""
    failed = {}
    for name in MODULES:
        try:
            importlib.import_module(name)
        except Exception as exc:
            failed[name] = f"{type(exc).__name__}: {exc}"
    assert failed == {}
