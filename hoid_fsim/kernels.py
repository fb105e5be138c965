"""The compiled (numba) kernels: whether this version's kernels have been compiled into the cache
yet, so that a command can say that its first run after an install or an update compiles them
(about 30 s on a 2-core machine) rather than be silent. No numerics here.

A marker file in numba's cache folder, named by a hash of the kernels' source files, is written
after a run has compiled them: numba's own cache holds only the kernels a command has used, so
it cannot tell a cold cache from one that simply lacks the batched monitor's kernels.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

#: the modules that hold ``@njit(cache=True)`` kernels
MODULES = ("ident/d2c.py", "ident/rls.py", "ident/iv.py", "detect/band.py", "detect/cusum.py",
           "detect/loop.py", "detect/projcusum.py")  # fmt: skip


def cache_dir() -> Path:
    return Path(os.environ.get("NUMBA_CACHE_DIR") or Path.home() / ".cache" / "hoid-fsim" / "numba")


def marker() -> Path:
    """The marker of this version's kernels: their sources' hash."""
    root = Path(__file__).parent
    h = hashlib.sha1()
    for m in MODULES:
        h.update((root / m).read_bytes())
    return cache_dir() / f"hoid-fsim-kernels-{h.hexdigest()[:16]}.compiled"


def cold() -> bool:
    """True until a run has compiled this version's kernels."""
    try:
        return not marker().exists()
    except OSError:
        return False


def mark_compiled() -> None:
    """After a run: its kernels are in the cache (a read-only cache folder: say nothing)."""
    try:
        m = marker()
        m.parent.mkdir(parents=True, exist_ok=True)
        m.touch()
    except OSError:
        pass
