"""Engines that step the controlled element: ``y`` (attitude), ``step(u, Kc, wc)``, ``close()``."""

from __future__ import annotations

from ..params import ENGINES


def make_engine(name: str, n: int, dt: float, scenario=None):
    """Build the engine ``name`` for a batch of ``n`` runs at step ``dt`` (``airframe`` takes
    its aircraft and events from ``scenario``)."""
    if name == "airframe":
        from .airframe import AirframeEngine

        return AirframeEngine(n, dt, scenario.airframe, scenario.events)
    if name == "native":
        from .native import NativeCE

        return NativeCE(n, dt)
    if name == "jsbsim":
        from .jsbsim_ce import JSBSimCE

        return JSBSimCE(n, dt)
    raise ValueError(f"unknown engine {name!r} (choose from {', '.join(ENGINES)})")
