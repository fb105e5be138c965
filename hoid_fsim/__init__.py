"""hoid-fsim: online identification of a pilot's manual control and detection of adaptation."""

import os as _os

# numba caches compiled kernels. By default it writes them next to the sources, i.e. into
# site-packages/hoid_fsim for a regular install; pip's uninstall leaves those folders behind,
# and they then shadow a later editable install (the README's two commands in one environment
# broke every node process that way). A user cache folder keeps the package folder clean.
# Set before any submodule imports numba; an explicit NUMBA_CACHE_DIR wins.
_os.environ.setdefault(
    "NUMBA_CACHE_DIR",
    _os.path.join(
        _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache"),
        "hoid-fsim",
        "numba",
    ),
)
