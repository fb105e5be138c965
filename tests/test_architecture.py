"""The layout's rules, checked: the import graph, the one closed loop, the written contracts."""

from __future__ import annotations

import ast
import threading
from pathlib import Path

import numpy as np
import pytest

import hoid_fsim

ROOT = Path(hoid_fsim.__file__).parent


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (module level and inside functions)."""
    mods = {}
    for p in ROOT.rglob("*.py"):
        parts = ("hoid_fsim",) + p.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = p
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                for a in node.names:
                    t = f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod
                    if t in mods and t != m:
                        graph[m].add(t)
            elif isinstance(node, ast.Import):
                graph[m] |= {a.name for a in node.names if a.name in mods and a.name != m}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_has_no_cycle_and_the_bus_never_imports_the_experiment():
    g = import_graph()
    assert len(g) > 40  # the scan found the package
    assert "hoid_fsim.bridge.mavlink" in g  # and the MAVLink bridge inside it
    assert cycles(g) == []
    up = [
        (a, b)
        for a, bs in g.items()
        for b in bs
        if a.startswith(("hoid_fsim.nodes", "hoid_fsim.bus", "hoid_fsim.sim", "hoid_fsim.bridge"))
        and b.startswith("hoid_fsim.experiment")
    ]
    assert up == []
    # the numerics know nothing of the bus
    low = [
        (a, b)
        for a, bs in g.items()
        for b in bs
        if a.startswith(
            (
                "hoid_fsim.ident",
                "hoid_fsim.detect",
                "hoid_fsim.pilot",
                "hoid_fsim.sim",
                "hoid_fsim.plant",
                "hoid_fsim.task",
            )
        )
        and b.startswith(("hoid_fsim.nodes", "hoid_fsim.bus", "hoid_fsim.station", "hoid_fsim.bridge"))
    ]
    assert low == []


def test_the_packages_form_layers_too():
    """No cycle between packages either: shared names (e.g. the engine names a scenario is
    checked against) live in params, below both."""
    g = import_graph()
    top = lambda m: m.split(".")[1] if "." in m else m  # noqa: E731
    pk: dict[str, set[str]] = {}
    for a, bs in g.items():
        pk.setdefault(top(a), set()).update(top(b) for b in bs if top(b) != top(a))
    for b in {x for v in pk.values() for x in v}:
        pk.setdefault(b, set())
    assert cycles(pk) == []


def test_monitoring_is_one_package_without_io_and_the_node_only_moves_bytes():
    """What turns samples into estimates and alerts lives in hoid_fsim.monitoring, which imports
    no zenoh and no node; the monitor node holds no monitoring logic of its own (it imports the
    station core and publishes)."""
    g = import_graph()
    mon = [m for m in g if m.startswith("hoid_fsim.monitoring")]
    assert {
        "hoid_fsim.monitoring.stream",
        "hoid_fsim.monitoring.station",
        "hoid_fsim.monitoring.bank",
    } <= set(mon)
    up = [(a, b) for a in mon for b in g[a] if b.startswith(("hoid_fsim.nodes", "hoid_fsim.station"))]
    assert up == []
    for m in mon:
        rel = Path(*m.split(".")[1:])
        path = ROOT / rel / "__init__.py" if (ROOT / rel).is_dir() else (ROOT / rel).with_suffix(".py")
        tree = ast.parse(path.read_text())
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and not n.level}
        assert not any(x == "zenoh" or x.startswith("zenoh.") for x in names), m
    node = g["hoid_fsim.nodes.monitor"]
    assert "hoid_fsim.monitoring.station" in node
    # no estimator or detector of its own: those come through the station core
    assert not any(b.startswith(("hoid_fsim.ident", "hoid_fsim.detect.")) for b in node), node


def test_no_module_outside_detect_imports_a_detectors_internals():
    """A detector module's public names are its __all__ (its configuration, per-sample and
    batched forms, recorded-run replay); its compiled kernels and helpers are its own. The
    batched monitor reaches a detector's batched form through ``detector.ragged(n)``."""
    import importlib

    bad = []
    for p in ROOT.rglob("*.py"):
        rel = p.relative_to(ROOT)
        if rel.parts[0] == "detect":
            continue
        pkg = ["hoid_fsim", *rel.parts[:-1]]
        for node in ast.walk(ast.parse(p.read_text())):
            if not isinstance(node, ast.ImportFrom):
                continue
            mod = (
                ".".join(pkg[: len(pkg) - node.level + 1] + [node.module or ""])
                if node.level
                else node.module
            )
            if not mod or not mod.startswith("hoid_fsim.detect."):
                continue
            public = getattr(importlib.import_module(mod), "__all__", None)
            for a in node.names:
                if a.name.startswith("_") or (public is not None and a.name not in public):
                    bad.append(f"{rel}: {mod}.{a.name}")
    assert bad == []
    for m in ("band", "cusum", "loop", "glr", "projcusum"):  # every detector module says what is public
        assert importlib.import_module(f"hoid_fsim.detect.{m}").__all__


def test_the_cycle_check_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.bus
@pytest.mark.slow
def test_the_experiment_and_the_sim_node_fly_the_same_loop(monkeypatch, tmp_path):
    """``simulate`` (``hoid-fsim run``, the experiment) and the bus sim node both go through
    :func:`hoid_fsim.sim.loop.loop`, and give the same samples."""
    from busutil import Hub, short_scenario

    from hoid_fsim.bus.session import open_session
    from hoid_fsim.nodes.pilot import SimulatedPilotNode
    from hoid_fsim.nodes.sim import SimNode
    from hoid_fsim.pilot.population import pick_subject
    from hoid_fsim.sim import loop as simloop
    from hoid_fsim.task.scenario import load_scenario

    calls = []
    real = simloop.loop

    def spy(engine, pilot, *a, **kw):
        calls.append(type(pilot).__name__)
        return real(engine, pilot, *a, **kw)

    monkeypatch.setattr(simloop, "loop", spy)
    f = tmp_path / "short.toml"
    f.write_text(short_scenario())
    sc = load_scenario(str(f))
    ref = simloop.simulate([simloop.RunSpec(sc, pick_subject(1, 0))], engine="native")
    hub = Hub()
    try:
        s1 = open_session("client", connect=[hub.endpoint])
        s2 = open_session("client", connect=[hub.endpoint])
        pilot = SimulatedPilotNode(s1, "arch", sc, subject=1, seed=0)
        sim = SimNode(s2, "arch", sc, engine="native")
        out: dict = {}
        th = threading.Thread(target=lambda: out.update(sim.run(wait_timeout=20)))
        th.start()
        th.join(120)
        sim.stop.set()
        sim.close()
        pilot.close()
        s1.close()
        s2.close()
    finally:
        hub.stop()
    # calibration pass + real pass of simulate, the calibration pass of the pilot node, the sim
    assert calls.count("BusPilot") == 1 and calls.count("SimulatedPilot") >= 2
    assert out and out["e"].size == ref.t.size
    np.testing.assert_array_equal(out["e"], ref["e"][0])
    np.testing.assert_array_equal(out["u"], ref["u"][0])


def test_the_providers_meet_the_written_contracts():
    from hoid_fsim import contracts as c
    from hoid_fsim.detect.names import NAMES
    from hoid_fsim.detect.registry import make_detector
    from hoid_fsim.ident.select import make_estimator
    from hoid_fsim.pilot.model import SimulatedPilot
    from hoid_fsim.plant import make_engine

    for nk in (28, "auto"):
        assert isinstance(make_estimator(nk), c.StreamEstimator)
    ref = {"Ke": np.ones(10), "Kedot": np.ones(10)}
    for name in NAMES:
        d = make_detector(name, reference=ref)
        assert isinstance(d, c.Detector), name
        assert set(d.view(None)) >= {"alarm", "t_alarm", "t_d"} and d.events == []
    eng = make_engine("native", 1, 0.01)
    assert isinstance(eng, c.Engine)
    assert isinstance(SimulatedPilot, type) and hasattr(SimulatedPilot, "act")


@pytest.mark.parametrize(
    "name,kind",
    [
        ("MA-Kedot", "band"),
        ("CUSUM", "statistic"),
        ("PCUSUM", "statistic"),
        ("GLR", "statistic"),
        ("LOOP", "statistic"),
    ],
)
def test_each_detector_view_has_the_shape_its_readers_expect(name, kind):
    """The station and the bridge tell a view's shape with ``bus.schema.view_kind``; every
    detector's view after real estimates has the keys of its TypedDict."""
    from hoid_fsim.bus.schema import view_kind
    from hoid_fsim.contracts import BandView, StatisticView
    from hoid_fsim.monitoring.stream import Monitor

    m = Monitor(detectors=[name])
    rng = np.random.default_rng(3)
    e = rng.normal(size=1500)
    u = np.convolve(e, [0, 0.05, 0.03], mode="same")
    for a, b in zip(e, u):
        m.update(a, b)
    v = m.views()[name]
    assert view_kind(v) == kind
    keys = (BandView if kind == "band" else StatisticView).__annotations__.keys() | {
        "alarm",
        "t_alarm",
        "t_d",
    }
    assert set(v) == set(keys)
