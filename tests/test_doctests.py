"""Every docstring example in the package runs and gives what it says."""

import doctest
import importlib
import pkgutil

import pytest

import hoid_fsim

MODULES = [m.name for m in pkgutil.walk_packages(hoid_fsim.__path__, "hoid_fsim.")]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    r = doctest.testmod(mod, optionflags=doctest.ELLIPSIS, report=True, verbose=False)
    assert r.failed == 0, f"{r.failed} of {r.attempted} examples failed in {name}"
