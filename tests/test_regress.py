"""``hoid-fsim regress``: [expect] tables checked at load time, run, reported, in JUnit XML."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from hoid_fsim.experiment.regress import load_checked
from hoid_fsim.task.expect import change_times
from hoid_fsim.task.scenario import ScenarioError, builtin_scenarios, load_scenario

TV = builtin_scenarios()["tv12f-t5"].read_text().split("# What `hoid-fsim regress`")[0]
TI = builtin_scenarios()["ti1"].read_text().split("# What `hoid-fsim regress`")[0]


def _write(tmp_path, name, base, expect):
    p = tmp_path / f"{name}.toml"
    p.write_text(base + "\n[expect]\n" + expect + "\n")
    return p


@pytest.mark.parametrize(
    "base,expect,words",
    [
        (TV, "detect_within = 5.0\ncolour = 1", ["unknown key expect.colour"]),
        (TI, "detect_within = 5.0", ["expect.detect_within needs a change", "has none"]),
        (TV, "rms_e = [2.0, 1.0]", ["expect.rms_e", "low <= high"]),
        (TV, 'estimates_within = 0.2\nestimates = ["Kd"]', ["unknown parameters ['Kd']"]),
        (TV, 'estimator = "ekf"\nno_false_alarm = true', ["expect.estimator"]),
        (TV, "subject = 1", ["asks for no check"]),
    ],
)
def test_impossible_or_unknown_expectations_fail_at_load_time(tmp_path, base, expect, words):
    with pytest.raises(ScenarioError) as ei:
        load_scenario(str(_write(tmp_path, "bad", base, expect)))
    for w in words:
        assert w in str(ei.value)


def test_a_detector_that_cannot_run_alone_is_refused(tmp_path):
    p = _write(tmp_path, "tica", TV, 'detector = "TICA-Kedot"\ndetect_within = 5.0')
    with pytest.raises(ScenarioError, match="expect.detector = 'TICA-Kedot' is not one of"):
        load_checked(p, explicit=True)
    plain = tmp_path / "plain.toml"
    plain.write_text(TV)
    with pytest.raises(ScenarioError, match="no \\[expect\\] table"):
        load_checked(plain, explicit=True)
    assert load_checked(plain, explicit=False) is None  # in a folder: skipped


def test_change_times_skip_events_that_change_nothing():
    assert change_times(load_scenario("c172-steady")) == []
    assert change_times(load_scenario("c172-elevator-loss")) == [45.0]
    assert change_times(load_scenario("ti1")) == []
    assert change_times(load_scenario("tv12f-t5")) == [pytest.approx(45.96)]


@pytest.mark.slow
def test_regress_passes_fails_and_writes_junit(tmp_path):
    good = _write(tmp_path, "good", TV, 'engine = "native"\ndetect_within = 10.0\nno_false_alarm = true')
    bad = _write(tmp_path, "bad", TV, 'engine = "native"\ndetect_within = 1.0\nrms_e = [0.5, 1.1]')
    cmd = [sys.executable, "-m", "hoid_fsim.cli", "regress"]
    p = subprocess.run([*cmd, str(good)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "PASS" in p.stdout and "FAIL" not in p.stdout
    junit = tmp_path / "r.xml"
    p = subprocess.run([*cmd, str(good), str(bad), "--jobs", "1", "--junit", str(junit)],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 1, p.stderr
    suite = ET.parse(junit).getroot()
    assert suite.get("tests") == "4" and suite.get("failures") == "1"
    # one job: the cases' times add up to the suite's (each check has its share of its flight)
    cases = sum(float(c.get("time")) for c in suite.iter("testcase"))
    assert 0.5 * float(suite.get("time")) < cases <= float(suite.get("time"))
    failed = [c for c in suite.iter("testcase") if c.find("failure") is not None]
    assert [c.get("name") for c in failed] == ["detect_within[45.96 s]"]
    assert "expected PCUSUM alarm in [45.96, 46.96] s" in failed[0].find("failure").get("message")
    p = subprocess.run([*cmd, str(tmp_path / "missing.toml")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "no scenario file or folder" in p.stderr
