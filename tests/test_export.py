"""``hoid-fsim export``: recordings as MATLAB / Octave .mat files, read back with scipy."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from busutil import short_scenario
from scipy.io import loadmat

from hoid_fsim.experiment.single import run_scenario
from hoid_fsim.monitoring.stream import monitor_factory
from hoid_fsim.recording import RecordingError, load_any, read_recording, to_matlab, write_mat
from hoid_fsim.task.scenario import load_scenario


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    f = d / "short.toml"
    f.write_text(short_scenario())
    res = run_scenario(
        load_scenario(str(f)), engine="native", monitor_factory=monitor_factory(detectors=["CUSUM"])
    )
    res.write(d / "out")
    return d / "out"


def test_a_run_folder_exports_every_column_and_the_summary(run_dir, tmp_path):
    cols, summary, alerts = load_any(run_dir)
    write_mat(tmp_path / "r.mat", cols, summary, alerts)
    m = loadmat(tmp_path / "r.mat", simplify_cells=True)
    csv_cols, _ = read_recording(run_dir / "recording.csv")
    assert set(m["columns"]) == {k.replace("-", "_") for k in csv_cols}
    for k, v in csv_cols.items():
        np.testing.assert_array_equal(m["columns"][k], v)
    assert m["summary"]["scenario"] == "SHORT-TV" and m["summary"]["seed"] == 0
    assert m["hoid_fsim_export"] == 1


@pytest.mark.skipif(
    shutil.which("octave-cli") is None,
    reason="GNU Octave is not installed (Debian: apt-get install --no-install-recommends octave): "
    "the MAT file is read back with scipy only",
)
def test_gnu_octave_reads_the_exported_file(run_dir, tmp_path):
    cols, summary, alerts = load_any(run_dir)
    write_mat(tmp_path / "r.mat", cols, summary, alerts)
    script = (
        "s = load('r.mat'); c = s.columns; "
        "printf('%d %.12g %.12g %s %d\\n', numel(c.e), c.e(end), c.u(100), "
        "s.summary.scenario, s.summary.seed);"
    )
    r = subprocess.run(["octave-cli", "--no-gui", "--quiet", "--eval", script], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    n, e_end, u_100, name, seed = r.stdout.split()
    assert int(n) == cols["e"].size and name == "SHORT-TV" and int(seed) == 0
    assert float(e_end) == pytest.approx(cols["e"][-1], rel=1e-11)
    assert float(u_100) == pytest.approx(cols["u"][99], rel=1e-11)


def test_a_recorder_file_exports_its_alerts(tmp_path):
    rec = tmp_path / "bus.jsonl"
    lines = [{"hoid_recording": 1, "station": "s1", "started": 0.0}]
    for i in range(5):
        msg = {"schema": "hoid.loop", "seq": i, "run": "r1", "t": i * 0.01, "e": 0.1 * i, "u": 0.0}
        lines.append({"rx": i, "key": "hoid/s1/loop", "msg": msg})
    alert = {"run": "r1", "kind": "adaptation", "severity": "warning", "text": "CUSUM", "detector": "CUSUM"}
    lines.append({"rx": 9, "key": "hoid/s1/alert", "msg": {**alert, "t": 0.04}})
    rec.write_text("\n".join(json.dumps(x) for x in lines) + "\n{cut by a crash\n")
    cols, summary, alerts = load_any(rec)
    assert summary["skipped_lines"] == 1 and len(alerts) == 1
    write_mat(tmp_path / "b.mat", cols, summary, alerts)
    m = loadmat(tmp_path / "b.mat", simplify_cells=True)
    np.testing.assert_allclose(m["columns"]["e"], 0.1 * np.arange(5))
    a = m["alerts"][0] if isinstance(m["alerts"], (list, np.ndarray)) else m["alerts"]
    assert a["kind"] == "adaptation" and a["detector"] == "CUSUM"


def test_a_recorder_file_is_scanned_in_one_pass(tmp_path):
    """Columns on the run's grid (a repeated seq: its last copy; a missing one: NaN), the per-sample
    stick and display traffic counted but not kept, the first raised detection of each detector."""
    from hoid_fsim.recording import scan_log

    rec = tmp_path / "bus.jsonl"
    lines = [{"hoid_recording": 1, "station": "s3", "started": 0.0}]
    for i in (0, 1, 1, 3):  # seq 1 twice (its second copy counts), seq 2 never arrived
        msg = {"schema": "hoid.loop", "seq": i, "run": "r1", "t": i * 0.01, "e": float(i), "u": 0.5,
               "truth": {"Ke": 0.09}}  # fmt: skip
        lines.append({"rx": i, "key": "hoid/s3/loop", "msg": msg})
        lines.append({"rx": i, "key": "hoid/s3/stick", "msg": {"schema": "hoid.stick", "u": 0.5}})
    lines[5]["msg"] = {**lines[5]["msg"], "e": 7.0}
    est = {"schema": "hoid.estimate", "run": "r1", "sample": 3, "t": 0.03, "status": "OK", "Ke": 0.1,
           "Kedot": None, "wnm": 11.0, "zeta_nm": 0.3, "tau": 0.27,
           "detectors": {"GLR": {"stat": 1.0}}}  # fmt: skip
    lines.append({"rx": 5, "key": "hoid/s3/estimate", "msg": est})
    for n, td in ((1, 0.01), (2, 0.02)):
        a = {
            "run": "r1",
            "kind": "adaptation",
            "state": "raised",
            "detector": "GLR",
            "t_d": td,
            "id": f"r1:GLR:{n}",
        }
        lines.append({"rx": 6, "key": "hoid/s3/alert", "msg": a})
        lines.append({"rx": 7, "key": "hoid/s3/alert", "msg": {**a, "state": "settled", "t_d": 99.0}})
    rec.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    scan = scan_log(rec)
    assert scan.station == "s3" and scan.counts == {"stick": 4} and scan.bad == 0
    cols, summary, alerts = load_any(rec)
    np.testing.assert_array_equal(cols["e"], [0.0, 7.0, np.nan, 3.0])
    np.testing.assert_array_equal(cols["Ke_true"], [0.09, 0.09, np.nan, 0.09])
    np.testing.assert_array_equal(cols["Ke_est"], [np.nan, np.nan, np.nan, 0.1])
    assert np.isnan(cols["Kedot_est"][3]) and cols["status_est"][3] == 0
    assert summary["detections"] == {"GLR": 0.01} and len(alerts) == 4
    with pytest.raises(RecordingError, match="not a hoid-fsim recorder file"):
        (tmp_path / "x.jsonl").write_text(json.dumps({"rx": 1}) + "\n")
        load_any(tmp_path / "x.jsonl")


def test_names_and_values_become_matlab_friendly():
    out = to_matlab({"e": [1.0, 2.0]}, {"MA-Kedot": None, "1st": True, "mix": [1, "a"], "v": [1, 2]}, [])
    s = out["summary"]
    assert set(s) == {"MA_Kedot", "x1st", "mix", "v"}
    assert s["MA_Kedot"].shape == (0, 0) and s["x1st"] == 1 and s["mix"].dtype == object
    np.testing.assert_array_equal(s["v"], [1.0, 2.0])


def test_bad_inputs_say_what_is_wrong(tmp_path):
    with pytest.raises(RecordingError, match="no bus.jsonl or recording.csv"):
        load_any(tmp_path)
    (tmp_path / "x.jsonl").write_text('{"not": "a recording"}\n')
    with pytest.raises(RecordingError, match="not a hoid-fsim recorder file"):
        load_any(tmp_path / "x.jsonl")
    p = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "export", str(tmp_path)], capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2 and "--mat FILE.mat" in p.stderr
