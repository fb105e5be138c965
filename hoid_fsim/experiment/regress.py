"""Scenario regression checks (``hoid-fsim regress``): fly each scenario that carries an
``[expect]`` table (:mod:`hoid_fsim.task.expect`) with its seeded simulated pilot, in process,
and check every expectation; a JUnit XML report for CI systems."""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..detect.names import NAMES
from ..task.expect import Expectations, change_times
from ..task.scenario import Scenario, ScenarioError, load_scenario


@dataclass(frozen=True)
class Check:
    """One expectation of one scenario: what was asked, what the run gave, and whether it holds."""

    scenario: str
    file: str
    name: str
    expected: str
    got: str
    ok: bool
    seconds: float = 0.0

    def asdict(self) -> dict:
        return asdict(self)


def find_scenarios(paths) -> list[Path]:
    """Scenario files: given directly, every ``*.toml`` under a folder (sorted), the name of an
    installed scenario (``tv12f-t5``), or ``installed`` for all of them."""
    from ..task.scenario import builtin_scenarios

    installed = builtin_scenarios()
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.glob("*.toml"))
        elif p.is_file():
            out.append(p)
        elif str(p) == "installed":
            out += [Path(str(installed[k])) for k in sorted(installed)]
        elif str(p) in installed:
            out.append(Path(str(installed[str(p)])))
        else:
            raise FileNotFoundError(
                f"no scenario file or folder at {p} (nor an installed scenario of that name)"
            )
    return out


def load_checked(path: Path, explicit: bool) -> Scenario | None:
    """The scenario if it carries expectations; None for one in a folder without them; a
    ScenarioError for a file given by name without them, or with a detector not registered."""
    sc = load_scenario(str(path))
    if sc.expect is None:
        if explicit:
            raise ScenarioError(f"{path}: no [expect] table: nothing to check")
        return None
    usable = [n for n in NAMES if not n.startswith("TICA")]
    if sc.expect.detector not in usable:
        raise ScenarioError(
            f"{path}: expect.detector = {sc.expect.detector!r} is not one of {', '.join(usable)}"
        )
    return sc


def check_scenario(path: str) -> list[Check]:
    """Fly the scenario at ``path`` once and check each of its expectations."""
    from ..experiment.single import run_scenario
    from ..monitoring.stream import monitor_factory

    sc = load_scenario(path)
    exp: Expectations = sc.expect
    t0 = time.perf_counter()
    names = [exp.detector]
    res = run_scenario(
        sc,
        subject=exp.subject,
        seed=exp.seed,
        engine=exp.engine,
        monitor_factory=monitor_factory(detectors=names, estimator=exp.estimator),
        variant=exp.population,
    )
    secs = time.perf_counter() - t0
    s = res.summary
    events = s["detection_events"][exp.detector]
    alarms = [e["t_alarm"] for e in events]
    changes = change_times(sc)
    out = []

    def add(name, expected, got, ok):
        out.append((name, expected, got, bool(ok)))

    if exp.detect_within is not None:
        for tc in changes:
            hit = [a for a in alarms if tc <= a <= tc + exp.detect_within]
            late = [a for a in alarms if a >= tc]
            if hit:
                got = f"alarm {hit[0]:.2f} s"
            else:
                got = f"first alarm after it {late[0]:.2f} s" if late else "no alarm"
            add(
                f"detect_within[{tc:g} s]",
                f"{exp.detector} alarm in [{tc:g}, {tc + exp.detect_within:g}] s",
                got,
                hit,
            )
    if exp.no_false_alarm:
        end = changes[0] if changes else float("inf")
        early = [a for a in alarms if a < end]
        where = f"before {end:g} s" if changes else "in the run"
        add(
            "no_false_alarm",
            f"no {exp.detector} alarm {where}",
            f"alarm {early[0]:.2f} s" if early else "none",
            not early,
        )
    if exp.rms_e is not None:
        lo, hi = exp.rms_e
        add("rms_e", f"{lo:g} <= RMS(e) <= {hi:g} deg", f"{s['rms_e']:.3f} deg", lo <= s["rms_e"] <= hi)
    if exp.max_abs_e is not None:
        m = float(np.nanmax(np.abs(res.columns["e"])))
        add("max_abs_e", f"max |e| <= {exp.max_abs_e:g} deg", f"{m:.2f} deg", m <= exp.max_abs_e)
    if exp.estimates_within is not None:
        est, tru = s["estimates"]["median_last_20s"], s["estimates"]["truth_last_20s"]
        for p in exp.estimates:
            rel = abs(est[p] / tru[p] - 1.0) if est.get(p) is not None and tru[p] else float("inf")
            got = f"{rel:.3f} ({est[p]:.4g} vs {tru[p]:.4g})" if est.get(p) is not None else "no estimate"
            add(
                f"estimates_within[{p}]",
                f"|{p} / truth - 1| <= {exp.estimates_within:g}",
                got,
                rel <= exp.estimates_within,
            )
    share = round(secs / max(1, len(out)), 3)  # the flight's time shared by its checks
    return [Check(sc.name, path, name, want, got, ok, seconds=share) for name, want, got, ok in out]


def run_regress(paths, jobs: int = 1, progress=None) -> list[Check]:
    """Every check of every scenario in ``paths`` (files, or folders of ``*.toml``). Scenarios
    are loaded and checked first (errors before any run); then flown on ``jobs`` processes."""
    files = find_scenarios(paths)
    explicit = {
        f for p in paths if not Path(p).is_dir() and str(p) != "installed" for f in find_scenarios([p])
    }
    todo = [str(f) for f in files if load_checked(f, f in explicit) is not None]
    if not todo:
        raise ScenarioError("no scenario with an [expect] table among " + ", ".join(map(str, paths)))
    results: list[Check] = []
    if jobs <= 1:
        for i, f in enumerate(todo):
            results += check_scenario(f)
            if progress:
                progress(i + 1, len(todo))
        return results
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for i, r in enumerate(pool.map(check_scenario, todo)):
            results += r
            if progress:
                progress(i + 1, len(todo))
    return results


def junit_xml(results: list[Check], seconds: float) -> str:
    """A JUnit XML report: one test suite, one test case per check (class = scenario). A case's
    time is its share of its scenario's flight, so the cases add up to the flights' time (with
    ``--jobs N`` up to N times the suite's wall time ``seconds``)."""
    fails = sum(not r.ok for r in results)
    suite = ET.Element("testsuite", name="hoid-fsim regress", tests=str(len(results)),
                       failures=str(fails), errors="0", time=f"{seconds:.2f}")  # fmt: skip
    for r in results:
        case = ET.SubElement(suite, "testcase", classname=r.scenario, name=r.name, file=r.file,
                             time=f"{r.seconds:.3f}")  # fmt: skip
        if not r.ok:
            f = ET.SubElement(case, "failure", message=f"expected {r.expected}, got {r.got}")
            f.text = f"{r.scenario} ({r.file}): {r.name}: expected {r.expected}, got {r.got}"
    return ET.tostring(suite, encoding="unicode", xml_declaration=True)


def format_table(results: list[Check]) -> str:
    rows = [("scenario", "check", "expected", "got", "")] + [
        (r.scenario, r.name, r.expected, r.got, "PASS" if r.ok else "FAIL") for r in results
    ]
    w = [max(len(r[j]) for r in rows) for j in range(5)]
    return "\n".join("  ".join(c.ljust(w[j]) for j, c in enumerate(r)).rstrip() for r in rows)
