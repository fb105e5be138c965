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

#: the entry points a user scripts with (loaded on first use, so that ``import hoid_fsim`` and the
#: command line stay quick)
_API = {
    "load_scenario": ("hoid_fsim.task.scenario", "load_scenario"),
    "run_scenario": ("hoid_fsim.experiment.single", "run_scenario"),
    "monitor_factory": ("hoid_fsim.monitoring.stream", "monitor_factory"),
    "Monitor": ("hoid_fsim.monitoring.stream", "Monitor"),
    "make_detector": ("hoid_fsim.detect.registry", "make_detector"),
    "register_detector": ("hoid_fsim.detect.registry", "register"),
    "DetectorSpec": ("hoid_fsim.detect.registry", "DetectorSpec"),
    "DetectionEvent": ("hoid_fsim.detect.event", "DetectionEvent"),
    "make_estimator": ("hoid_fsim.ident.select", "make_estimator"),
    "identify_arrays": ("hoid_fsim.ident.replay", "identify_arrays"),
    "run_on_traces": ("hoid_fsim.detect.registry", "run_on_traces"),
    "read_recording": ("hoid_fsim.recording", "read_recording"),
    "load_recording": ("hoid_fsim.recording", "load_any"),
    "population": ("hoid_fsim.pilot.population", "population"),
    "scenario_bounds": ("hoid_fsim.experiment.bound", "scenario_bounds"),
    "open_session": ("hoid_fsim.bus.session", "open_session"),
}
__all__ = sorted(_API)


def __getattr__(name: str):
    """``hoid_fsim.run_scenario`` etc.: the public API, imported when first used."""
    if name in _API:
        import importlib

        mod, attr = _API[name]
        value = getattr(importlib.import_module(mod), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hoid_fsim' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
