"""A real airframe from JSBSim's bundled aircraft, flown in pitch attitude, with damage events.

What the pilot sees and does (the compensatory task of the paper on a real aircraft):

- the display error is ``e = f_t - y`` with ``y = theta - theta_trim`` [deg], the pitch attitude
  relative to its trimmed value (cruise trim by JSBSim's ``do_simple_trim``);
- the aircraft flown is a derived copy of the stock one (:func:`derived_aircraft`) whose flight
  control has the task's own JSBSim system, ``aircraft/systems/hoid_pitch_task.xml``, before the
  aircraft's channels: the stick, the SAS and the wings leveller below are JSBSim FCS
  components, and this engine only sets the stick and the events' properties;
- the stick ``u`` commands the elevator: ``fcs/elevator-cmd-norm = -stick_gain * eff * u + sas``
  (positive elevator command pitches the nose down, so positive stick is nose up). Unlike the CE,
  the aircraft's attitude response stays nearly flat (about 5-7 deg per stick unit at 0.32) from 2
  to 6 rad/s, so a pilot with the CE's lead would cross over a second time near 5 rad/s and go
  unstable (measured). As McRuer's crossover model predicts for this K/s-like response, the
  simulated pilot flies it with little lead: its H_c1 state with Kedot scaled by
  ``pilot_Kedot0`` = 0.1, with ``stick_gain`` = 0.35 (measured over the 8 subjects: 0.3-0.4 fly
  stably, 0.5 destabilises three of them, a gain margin of only about 1.4);
- ``sas`` is a simple stability augmentation (not part of the stock aircraft): pitch damper and
  attitude stiffness ``kq q + ktheta (theta - theta_trim)``, engaged after the trim;
- a wings-leveller ``-(kphi phi + kp p)`` on the roll trim input keeps the lateral axis from
  wandering off (the aileron stays where the trim put it); throttle stays at its trimmed value;
- ``cg_mass``, ``cg_shift``, ``cg_weight`` move a point mass before the trim: the configuration
  the flight starts in (``c172-rss-*``: ballast that makes a relaxed-stability airframe);
- ``pilot_regression`` (default true): the pilot backs off an oscillation
  (:class:`hoid_fsim.pilot.model.Regression`); ``pilot_adapt = "crossover"``: the pilot's gains on
  every configuration are the crossover model's (:func:`hoid_fsim.sim.spectra.crossover_gains`)
  instead of the scalings below.

Events (``[[event]]`` tables in the scenario, parsed by :mod:`hoid_fsim.task.airframe`), each at
time ``t`` [s from the run start]:

- ``elevator_effectiveness``: ``value`` is the remaining fraction of elevator effectiveness
  (the command is scaled: equivalent to a smaller Cm_delta_e while the surface is not saturated);
- ``cg_shift``: point mass ``mass`` (index) moves ``value`` inches aft (and gets ``weight`` lb
  if given): a real aft CG shift, less static margin;
- ``sas_off``: the stability augmentation disengages; ``sas_on``: it engages again.

A flight may list several events, and a later one may undo an earlier one (SAS off at 45 s, on
again at 150 s; effectiveness 0.5, then 1.0; a CG shift and its opposite). The simulated pilot
adapts after each event that changes the vehicle, with its own lag and at the fastest rate it
can: on a degraded vehicle it scales its gains again by ``pilot_Ke`` and ``pilot_Kedot``
(defaults 1.0 and 2.0: more lead), on a restored one it goes back to its airframe gains
(:func:`hoid_fsim.task.airframe.pilot_schedule`; an event may state its own scalings).
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..task.airframe import AirframeSpec, Event, vehicle_states


class AirframeEngine:
    """A batch of ``n`` trimmed JSBSim airframes with the CE engine interface (``y``, ``step``);
    ``Kc``, ``wc`` passed to :meth:`step` are ignored."""

    name = "airframe"

    def __init__(self, n: int, dt: float, spec: AirframeSpec, events=()):
        self.n, self.dt, self.spec, self.events = int(n), float(dt), spec, tuple(events)
        self.fdms: list = []
        self.nodes: list = []
        theta0: list[float] = []
        cg = vehicle_states(spec, ())[0][2]  # the configuration's own CG shift, before the trim
        for _ in range(self.n):
            fdm = trimmed_fdm(spec, dt, cg, task=True)
            pm = fdm.get_property_manager()
            self.nodes.append((pm.get_node("hoid/fcs/stick-norm"), pm.get_node("attitude/theta-deg")))
            theta0.append(fdm["attitude/theta-deg"])
            self.fdms.append(fdm)
        self.theta0 = np.array(theta0)
        self.eff = 1.0
        self.sas = spec.sas_kq != 0.0 or spec.sas_ktheta != 0.0
        self.i = 0
        self.next_event = 0
        self.applied: list[tuple[float, str]] = []  # (time applied, kind)
        self.y = np.zeros(self.n)

    def _apply(self, ev: Event) -> None:
        if ev.kind == "elevator_effectiveness":
            self.eff = ev.value
        elif ev.kind == "sas_off":
            self.sas = False
        elif ev.kind == "sas_on":
            self.sas = self.spec.sas_kq != 0.0 or self.spec.sas_ktheta != 0.0
        elif ev.kind == "cg_shift":
            for fdm in self.fdms:
                shift_mass(fdm, ev.mass, ev.value, ev.weight)
        self.applied.append((self.i * self.dt, ev.kind))

    @property
    def eff(self) -> float:
        """The remaining fraction of elevator effectiveness (``hoid/fcs/elevator-effectiveness``)."""
        return self._eff

    @eff.setter
    def eff(self, value: float) -> None:
        self._eff = float(value)
        self._set("hoid/fcs/elevator-effectiveness", self._eff)

    @property
    def sas(self) -> bool:
        """Whether the SAS is engaged (``hoid/fcs/sas-engaged``)."""
        return self._sas

    @sas.setter
    def sas(self, on: bool) -> None:
        self._sas = bool(on)
        self._set("hoid/fcs/sas-engaged", float(self._sas))

    def _set(self, prop: str, value: float) -> None:
        for fdm in self.fdms:
            fdm[prop] = value

    def step(self, u, Kc=None, wc=None) -> None:
        t = self.i * self.dt
        while self.next_event < len(self.events) and self.events[self.next_event].t <= t + 1e-9:
            self._apply(self.events[self.next_event])
            self.next_event += 1
        y = np.empty(self.n)
        for k, (fdm, (stick, theta)) in enumerate(zip(self.fdms, self.nodes)):
            stick.set_double_value(float(u[k]))
            fdm.run()
            y[k] = theta.get_double_value() - self.theta0[k]
        self.y = y
        self.i += 1

    def close(self) -> None:
        self.fdms.clear()
        self.nodes.clear()


#: the longitudinal states of JSBSim's linearisation (FGLinearization's ``x_names``) and its
#: elevator input
LONGITUDINAL = ("Vt", "Alpha", "Theta", "Q", "Rpm0", "Alt")
ELEVATOR = "DeCmd"


#: the task's JSBSim system (``aircraft/systems``), and the suffix of the aircraft that flies it
SYSTEM = "hoid_pitch_task"
DERIVED = "-hoid"


def systems_dir() -> Path:
    """Folder of the JSBSim systems installed with the package."""
    from .jsbsim_ce import aircraft_dir

    return aircraft_dir() / "systems"


def cache_dir() -> Path:
    """Where the derived aircraft are kept: ``$XDG_CACHE_HOME/hoid-fsim/aircraft`` (default
    ``~/.cache``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hoid-fsim" / "aircraft"


@functools.cache
def derived_aircraft(model: str) -> Path:
    """The aircraft folder holding ``MODEL-hoid``: JSBSim's stock ``MODEL.xml`` with the task's
    system (:data:`SYSTEM`) listed before its ``<flight_control>``, so that the task's channels
    run first in each frame. Written at run time, so that the stock aircraft's files are neither
    copied into this project nor changed, into :func:`cache_dir` under a hash of the stock file
    and the system (made once by whichever process comes first, atomically; another JSBSim or
    another system gets its own). Where the cache cannot be written, into a temporary folder
    removed at exit."""
    import jsbsim

    from .jsbsim_ce import EngineError

    stock = Path(jsbsim.get_default_root_dir()) / "aircraft" / model / f"{model}.xml"
    if not stock.is_file():
        raise EngineError(f"JSBSim has no aircraft {model!r} ({stock} not found)")
    text = stock.read_text()
    at = text.find("<flight_control")
    if at < 0:
        raise EngineError(f"{stock} has no <flight_control> for the task's system to go before")
    system = (systems_dir() / f"{SYSTEM}.xml").read_bytes()
    key = hashlib.sha256(text.encode() + b"\0" + system).hexdigest()[:16]
    name = f"{model}{DERIVED}"
    try:
        root = cache_dir() / f"{model}-{key}"
        if (root / name / f"{name}.xml").is_file():
            return root
        root.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".part-", dir=root.parent))
    except OSError:
        root = tmp = Path(tempfile.mkdtemp(prefix="hoid-aircraft-"))
        atexit.register(shutil.rmtree, root, True)
    (tmp / name / "Systems").mkdir(parents=True)
    (tmp / name / f"{name}.xml").write_text(f'{text[:at]}<system file="{SYSTEM}"/>\n    {text[at:]}')
    (tmp / name / "Systems" / f"{SYSTEM}.xml").write_bytes(system)
    if tmp != root:
        try:
            tmp.rename(root)
        except OSError:  # another process made it first: the same files
            shutil.rmtree(tmp, ignore_errors=True)
    return root


def trimmed_fdm(spec: AirframeSpec, dt: float, cg=(), task: bool = False):
    """One FGFDMExec of the airframe trimmed in cruise, with the CG shifts ``cg`` (``((mass,
    (shift [in], weight or None)), ...)``, as :func:`hoid_fsim.task.airframe.vehicle_states`
    gives them) made before the trim; raises EngineError when it does not trim. ``task``: the
    derived aircraft (:func:`derived_aircraft`), its stick gain, SAS gains and wings leveller
    set, the trim made with them disengaged and the leveller engaged after it (the SAS is the
    caller's to engage); else the stock aircraft (its stick free, for the linearisation)."""
    import jsbsim

    from .jsbsim_ce import EngineError, captured_stdout, new_fdm

    if task:
        fdm = new_fdm(
            spec.model + DERIVED, dt, derived_aircraft(spec.model), Path(jsbsim.get_default_root_dir())
        )
        for name, value in (
            ("stick-gain", spec.stick_gain),
            ("sas-kq", spec.sas_kq),
            ("sas-ktheta", spec.sas_ktheta),
            ("leveller-kphi", spec.kphi),
            ("leveller-kp", spec.kp),
        ):
            fdm[f"hoid/fcs/{name}"] = value
    else:
        fdm = new_fdm(spec.model, dt)
    fdm["ic/h-sl-ft"] = spec.altitude_ft
    fdm["ic/vc-kts"] = spec.speed_kts
    fdm["ic/gamma-deg"] = 0.0
    fdm["propulsion/set-running"] = -1
    for m, (shift, weight) in cg:
        shift_mass(fdm, m, shift, weight)
    with captured_stdout() as log:
        ok = fdm.run_ic()
        try:
            fdm["simulation/do_simple_trim"] = 1
        except Exception as exc:  # JSBSim raises TrimFailureError
            ok = False
            log.append(str(exc))
    if not ok:
        raise EngineError(
            f"could not trim {spec.model} at {spec.speed_kts} kts, "
            f"{spec.altitude_ft} ft: {' '.join(''.join(log).split())[-300:]}"
        )
    if task:
        fdm["hoid/fcs/theta-trim-deg"] = fdm["attitude/theta-deg"]
        fdm["hoid/fcs/leveller-engaged"] = 1.0
    return fdm


def shift_mass(fdm, mass: int, shift: float, weight: float | None) -> None:
    """Move point mass ``mass`` (-1: the last) ``shift`` inches aft, and give it ``weight`` lb."""
    m = mass if mass >= 0 else _n_pointmasses(fdm) - 1
    key = f"inertia/pointmass-location-X-inches[{m}]"
    fdm[key] = fdm[key] + shift
    if weight is not None:
        fdm[f"inertia/pointmass-weight-lbs[{m}]"] = weight


@functools.lru_cache(maxsize=64)
def linear_vehicle(spec: AirframeSpec, state: tuple, dt: float):
    """The airframe's pitch attitude response to the stick, ``y / u`` [deg per stick unit], about
    its cruise trim in the vehicle configuration ``state`` (``(elevator effectiveness, SAS
    engaged, CG shifts)``, an entry of :func:`hoid_fsim.task.airframe.vehicle_states`), as a
    :class:`~hoid_fsim.lti.LinearVehicle` at step ``dt``.

    JSBSim linearises the trimmed aircraft (``FGLinearization``: A, B by finite differences);
    the longitudinal states are kept (:data:`LONGITUDINAL`), the loop this engine closes is
    added (``elevator = -stick_gain eff u + kq q + ktheta theta``, the SAS when engaged) and the
    result is discretised by zero-order hold (the stick is held over each step). Cached: one
    linearisation per configuration and process."""
    import jsbsim
    from scipy.signal import cont2discrete

    from ..lti import LinearVehicle

    eff, sas, cg = state
    fdm = trimmed_fdm(spec, dt, cg)
    lin = jsbsim.FGLinearization(fdm)
    names = list(lin.x_names)
    ix = [names.index(n) for n in LONGITUDINAL]
    A = np.asarray(lin.system_matrix)[np.ix_(ix, ix)]
    b = np.asarray(lin.input_matrix)[ix, list(lin.u_names).index(ELEVATOR)]
    th, q = LONGITUDINAL.index("Theta"), LONGITUDINAL.index("Q")
    if sas:  # elevator += kq q + ktheta theta[deg]
        k = np.zeros(len(ix))
        k[q], k[th] = spec.sas_kq, spec.sas_ktheta * np.degrees(1.0)
        A = A + np.outer(b, k)
    B = (-spec.stick_gain * eff * b)[:, None]
    C = np.zeros((1, len(ix)))
    C[0, th] = np.degrees(1.0)
    Ad, Bd, Cd, _, _ = cont2discrete((A, B, C, np.zeros((1, 1))), dt, method="zoh")
    label = f"{spec.model}: elevator {eff:g}, SAS {'on' if sas else 'off'}" + (f", CG {cg}" if cg else "")
    return LinearVehicle(Ad, Bd[:, 0], Cd[0], label)


def _n_pointmasses(fdm) -> int:
    cat = fdm.query_property_catalog("inertia/pointmass-weight-lbs")
    return sum(1 for line in cat.splitlines() if line.strip())
