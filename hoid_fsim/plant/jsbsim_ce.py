"""JSBSim engine for the controlled element: ``aircraft/hoid_ce`` (exact ZOH in its FCS).

One fresh ``FGFDMExec`` per run (a batch of ``n`` runs holds ``n`` of them), ``dt`` set before
the model is loaded, the console banner silenced (``JSBSIM_DEBUG=0`` before construction), no
output directives (so no stray files), the rigid body held down. The scenario sets the stick
and the CE parameters every step; the attitude comes back from ``hoid/ce/theta-deg``.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np


class EngineError(RuntimeError):
    """The flight model could not be set up (missing or broken aircraft file)."""


def aircraft_dir() -> Path:
    """Folder holding the aircraft installed with the package."""
    return Path(str(resources.files("hoid_fsim.aircraft")))


@contextlib.contextmanager
def captured_stdout():
    """Capture what C++ code writes to file descriptor 1 (JSBSim's std::cout) into a string
    list, so that it reaches the user only when something fails."""
    sys.stdout.flush()
    saved = os.dup(1)
    out: list[str] = []
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            yield out
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read().decode("utf-8", "replace"))


def new_fdm(model: str, dt: float, aircraft_path: Path | None = None, root: Path | None = None):
    """A fresh, silent FGFDMExec with ``model`` loaded at step ``dt``; raises EngineError."""
    os.environ["JSBSIM_DEBUG"] = "0"
    import jsbsim

    if aircraft_path is not None:
        f = Path(aircraft_path) / model / f"{model}.xml"
        if not f.is_file():
            raise EngineError(f"aircraft file not found: {f}")
    with captured_stdout() as log:
        fdm = jsbsim.FGFDMExec(str(root) if root else None)
        fdm.set_debug_level(0)
        fdm.set_dt(dt)
        if aircraft_path is not None:
            fdm.set_aircraft_path(str(aircraft_path))
        try:
            ok = fdm.load_model(model)
            err = None
        except Exception as exc:  # JSBSim raises on malformed XML
            ok, err = False, exc
    if not ok:
        said = " ".join("".join(log).split())[-400:]
        raise EngineError(
            f"JSBSim could not load aircraft {model!r}"
            + (f": {err}" if err else " (missing or invalid file)")
            + (f"; JSBSim said: {said}" if said else "")
        )
    return fdm


class JSBSimCE:
    """Batch of ``n`` JSBSim controlled elements with the :class:`NativeCE` interface."""

    name = "jsbsim"
    MODEL = "hoid_ce"

    def __init__(self, n: int = 1, dt: float = 0.01, aircraft_path: Path | None = None):
        self.n, self.dt = int(n), float(dt)
        self.fdms = []
        self.nodes = []
        path = aircraft_path or aircraft_dir()
        for _ in range(self.n):
            fdm = new_fdm(self.MODEL, self.dt, path)
            fdm["forces/hold-down"] = 1.0
            fdm["hoid/ce/h"] = self.dt
            fdm["ic/h-sl-ft"] = 5000.0
            if not fdm.run_ic():
                raise EngineError("JSBSim run_ic failed for the CE model")
            pm = fdm.get_property_manager()
            self.nodes.append(
                tuple(pm.get_node(p) for p in ("hoid/ce/u", "hoid/ce/Kc", "hoid/ce/wc", "hoid/ce/theta-deg"))
            )
            self.fdms.append(fdm)
        self.y = np.array([nd[3].get_double_value() for nd in self.nodes])

    def step(self, u, Kc, wc) -> None:
        y = np.empty(self.n)
        for k, (fdm, (nu, nkc, nwc, nth)) in enumerate(zip(self.fdms, self.nodes)):
            nu.set_double_value(float(u[k]))
            nkc.set_double_value(float(Kc[k]))
            nwc.set_double_value(float(wc[k]))
            fdm.run()
            y[k] = nth.get_double_value()
        self.y = y

    def close(self) -> None:
        self.fdms.clear()
        self.nodes.clear()
