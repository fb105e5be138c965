"""The compiled (numba) kernels: whether they are in the cache, so that a command can say that
the first run after an install compiles them (about 30 s on a 2-core machine) rather than be
silent. No numerics here."""

from __future__ import annotations

import importlib
import os
import pkgutil

#: the packages whose modules hold ``@njit(cache=True)`` kernels
PACKAGES = ("hoid_fsim.ident", "hoid_fsim.detect")


def uncached() -> list[str]:
    """The cached kernels whose cache entry is missing (``module.function``); empty when every
    one is there. An unknown layout of numba's cache counts as cached (no false notice)."""
    from numba.core.registry import CPUDispatcher

    out = []
    for pkg in PACKAGES:
        for m in pkgutil.iter_modules(importlib.import_module(pkg).__path__):
            mod = importlib.import_module(f"{pkg}.{m.name}")
            for name, obj in vars(mod).items():
                if not isinstance(obj, CPUDispatcher) or obj.__module__ != mod.__name__:
                    continue
                path = getattr(
                    getattr(getattr(obj, "_cache", None), "_cache_file", None), "_index_path", None
                )
                if path is not None and not os.path.exists(path):
                    out.append(f"{mod.__name__}.{name}")
    return out


def cache_dir() -> str:
    return os.environ.get("NUMBA_CACHE_DIR", "")
