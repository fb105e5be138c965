"""``hoid-fsim report`` (pushes and detectors, the paper's Tables 3-4 logic) on recordings whose
pushes are known, and ``hoid-fsim session`` (plan, Latin square, folders, resume)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from busutil import short_scenario

from hoid_fsim.human.report import evaluate, load_run
from hoid_fsim.human.session import PlanError, balanced_latin_square, load_plan
from hoid_fsim.nodes.stack import run_stack
from hoid_fsim.recording import push_times

DT, RUN_IN, N = 0.01, 5.0, 8692  # a TV12F-T5-like grid; the window starts at 5 s
M_ABS = RUN_IN + 40.96


def write_recording(folder, *, tv: bool, pushes=(), hold=0.3, alerts=(), scenario=None, condition=None):
    """A recorder file as the recorder writes it: header, start event, loop samples (button
    pressed for ``hold`` s from each push, run time), adaptation alerts ``(detector, t_d)``."""
    folder.mkdir(parents=True, exist_ok=True)
    run = "r" + folder.name
    cond = condition or ("TV12F" if tv else "TI1")
    lines = [{"hoid_recording": 1, "station": "s1", "started": 0.0}]

    def add(topic, seq, **msg):
        lines.append(
            {
                "rx": 0.0,
                "key": f"hoid/s1/{topic}",
                "msg": {"schema": f"hoid.{topic}", "version": 1, "seq": seq, "stamp": 0.0, "run": run, **msg},
            }
        )

    add(
        "event",
        0,
        kind="start",
        t=0.0,
        scenario=scenario or f"{cond}-T5",
        dt=DT,
        n_samples=N,
        run_in=RUN_IN,
        i_window=int(RUN_IN / DT),
        n_window=8192,
        condition=cond,
        M=M_ABS if tv else None,
    )
    rng = np.random.default_rng(len(folder.name))
    for i in range(N):
        t = i * DT
        b = any(p <= t + 1e-9 < p + hold for p in pushes)
        add("loop", i, t=t, e=float(rng.standard_normal() * 0.7), u=0.0, button=b)
    for k, (det, t_d) in enumerate(alerts):
        add(
            "alert",
            k,
            kind="adaptation",
            severity="warning",
            text="x",
            detector=det,
            t_d=t_d,
            t_alarm=t_d + 3.0,
        )
    add("event", 1, kind="end", t=N * DT, reason="complete", samples=N)
    with open(folder / "bus.jsonl", "w") as f:
        for obj in lines:
            f.write(json.dumps(obj) + "\n")
    return folder / "bus.jsonl"


def test_push_times_are_rising_edges():
    t = np.arange(10) * 0.1
    b = np.array([0, 1, 1, 0, np.nan, 1, 1, np.nan, 1, 0], dtype=float)
    assert push_times(t, b) == pytest.approx([0.1, 0.5])  # NaN neither ends nor starts a press


@pytest.mark.slow
def test_report_reproduces_the_paper_push_logic(tmp_path):
    """Every case of Sec. III.E, with the expected label derived from the constructed times."""
    cases = {  # name: (tv, pushes [run time], alerts, expected push label, expected CUSUM label)
        "tv_late": (True, [M_ABS + 5.0], [("CUSUM", M_ABS + 2.0)], "TP", "TP"),
        "tv_early": (True, [M_ABS - 10.0, M_ABS + 4.0], [("CUSUM", M_ABS - 1.0)], "FP", "FP"),
        "tv_runin": (True, [2.0], [("CUSUM", RUN_IN + 61.0)], "FP", "FP"),  # t_d beyond 60 s
        "tv_none": (True, [], [], "FN", "FN"),
        "tv_very_late": (True, [RUN_IN + 70.0], [("CUSUM", M_ABS + 12.0)], "TP", "TP"),  # no upper limit
        "ti_push": (False, [30.0], [("CUSUM", 50.0)], "FP", "FP"),
        "ti_none": (False, [], [], "TN", "TN"),
        "ti_none2": (False, [], [], "TN", "TN"),
    }
    for name, (tv, pushes, alerts, _, _) in cases.items():
        write_recording(tmp_path / "rec" / name, tv=tv, pushes=pushes, alerts=alerts)
    runs = [load_run(tmp_path / "rec" / n / "bus.jsonl") for n in cases]
    ev = evaluate(runs)
    for (name, (_tv, _pushes, _alerts, want_push, want_cusum)), row in zip(cases.items(), ev["runs"]):
        assert row["labels"]["push"] == want_push, name
        assert row["labels"]["CUSUM"] == want_cusum, name
        if pushes:  # run time, first push
            assert row["t_push"] == pytest.approx(pushes[0]), name
            assert len(row["pushes"]) == len(pushes), name  # a 0.3 s hold is one push
    labels = [c[3] for c in cases.values()]
    t4 = ev["table4"]["push"]
    for part, sel in (("TV", [c[0] for c in cases.values()]), ("TI", [not c[0] for c in cases.values()])):
        want = [lab for lab, s in zip(labels, sel) if s]
        for k in ("TP", "FP", "FN", "TN"):
            assert t4[part][k] == want.count(k), (part, k)
    n_ok = labels.count("TP") + labels.count("TN")
    assert t4["all"]["acc"] == pytest.approx(100.0 * n_ok / len(labels))
    lag = ev["lags"]["push"]["TV12F"]
    assert sorted(lag["lags"]) == pytest.approx(sorted([5.0, RUN_IN + 70.0 - M_ABS]))
    assert ev["lags"]["CUSUM"]["TV12F"]["lags"] == pytest.approx(sorted([2.0, 12.0]))
    # the command line: report files, JSON on stdout
    out = tmp_path / "report"
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "report", str(tmp_path / "rec"), "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    js = json.loads(p.stdout)
    assert js["table4"]["push"]["all"] == t4["all"]
    md = (out / "report.md").read_text()
    assert "Table 3 analogue" in md and "| TV12F-T5 |" in md and (out / "lags.png").stat().st_size > 5000


@pytest.mark.slow
def test_report_refuses_bad_input_clearly(tmp_path):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "bus.jsonl").write_text('{"not": "a recording"}\n')
    write_recording(tmp_path / "ok", tv=True, pushes=[M_ABS + 1.0])
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "report",
            str(tmp_path / "junk"),
            str(tmp_path / "ok"),
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 1 and "skipped" in p.stderr and "junk" in p.stderr
    assert (tmp_path / "r" / "report.md").is_file()  # the readable run is still reported
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "report", str(tmp_path / "nothing")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "no recording" in p.stderr
    # JSON on stdout is strict: a category with no runs (here: no TI run) has a null accuracy
    p = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "report", str(tmp_path / "ok"), "--out", str(tmp_path / "r"),
         "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    strict = json.loads(p.stdout, parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert strict["table4"]["push"]["TI"] == {"TP": 0, "FP": 0, "FN": 0, "TN": 0, "sum": 0, "acc": None}
    p = subprocess.run(  # a setting needs the detectors it sets (--detect)
        [sys.executable, "-m", "hoid_fsim.cli", "report", str(tmp_path / "ok"), "--set", "LOOP.h=3"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2 and "give them with --detect" in p.stderr


@pytest.mark.bus
@pytest.mark.slow
def test_pushes_over_the_bus_land_on_their_sample(tmp_path):
    """The simulated pilot presses at a known time through the whole stack (lockstep); the
    report finds the push on exactly that sample."""
    sc = tmp_path / "short.toml"
    sc.write_text(short_scenario())
    run_stack(
        str(sc), tmp_path / "a", engine="native", pilot_args=["--push-after", "1.37"], log=lambda m: None
    )
    r = load_run(tmp_path / "a" / "bus.jsonl")
    summ = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summ["pushes"] == pytest.approx([1.0 + 3.0 + 1.37])  # run time: run-in 1 s + M + lag
    assert r.M == pytest.approx(1.0 + 3.0) and r.t0_window == pytest.approx(1.0)  # run time
    assert r.pushes == pytest.approx([1.0 + 3.0 + 1.37])
    assert evaluate([r])["runs"][0]["labels"]["push"] == "TP"


def test_latin_square_is_balanced():
    for n in (2, 4, 6, 8):
        sq = balanced_latin_square(n)
        assert all(sorted(r) == list(range(n)) for r in sq)
        assert all(sorted(col) == list(range(n)) for col in zip(*sq))
        pairs = {(r[i], r[i + 1]) for r in sq for i in range(n - 1)}
        assert len(pairs) == n * (n - 1)  # each ordered pair once


def test_plan_errors_are_clear(tmp_path):
    cases = {
        "participant = 'P1'\nconditions = ['ti1']\ncolour = 3\n": "unknown key",
        "participant = 'P1'\nconditions = ['nope']\n": "scenario 'nope'",
        "participant = 'P1'\nconditions = 'ti1'\n": "conditions must be a list",
        "conditions = ['ti1']\n": "missing required key participant",
        "participant = 'P 1'\nconditions = ['ti1']\n": "participant = 'P 1' must be",
        "participant = 'P1'\nconditions = ['ti1']\ndetect = 'PCUSUM,NOPE'\n": (
            "detect .* unknown detector 'NOPE'"
        ),
        "participant = 'P1'\nconditions = ['ti1']\nblocks = -1\n": "blocks = -1 must be >= 0",
        "participant = 'P1'\nconditions = ['ti1']\nsettings = ['LOOP-W.skp=15']\n": (
            "settings: .* no setting 'skp'"
        ),
        "participant = 'P1'\nconditions = ['ti1']\ndetect = 'CUSUM'\nsettings = ['LOOP.h=3']\n": (
            "settings: .* LOOP is not among the detectors run"
        ),
        "participant = 'P1'\nconditions = ['ti1']\npause = 'later'\n": "pause",
        "participant = 'P1'\nconditions = ['ti1'\n": "not valid TOML",
    }
    for k, (text, msg) in enumerate(cases.items()):
        f = tmp_path / f"p{k}.toml"
        f.write_text(text)
        with pytest.raises(PlanError, match=msg):
            load_plan(str(f))
    f = tmp_path / "ok.toml"
    f.write_text("participant = 'P1'\nconditions = ['ti1']\nsettings = ['LOOP-W.skip=15']\n")
    assert load_plan(str(f)).settings == ["LOOP-W.skip=15"] and load_plan("paper").settings == []
    p = load_plan("paper")
    runs = p.runs()
    assert len(runs) == 4 + 3 * 8 and [r.part for r in runs[:4]] == ["training"] * 4
    blocks = [[r.scenario for r in runs if r.part == f"block {b}"] for b in (1, 2, 3)]
    assert all(sorted(b) == sorted(p.conditions) for b in blocks) and blocks[0] != blocks[1]


@pytest.mark.bus
@pytest.mark.slow
def test_session_runs_a_simulated_participant_and_resumes(tmp_path):
    (tmp_path / "short.toml").write_text(short_scenario())
    (tmp_path / "ti.toml").write_text(short_scenario("SHORT-TI", tv=False))
    plan = tmp_path / "plan.toml"
    plan.write_text(
        'participant = "P02"\npilot = "simulated"\nengine = "native"\npause = 0\n'
        'training = ["ti.toml"]\nblocks = 1\nconditions = ["short.toml", "ti.toml"]\n'
        'settings = ["LOOP-W.skip=15"]\n'  # reaches the monitor node as --set
    )
    cmd = [sys.executable, "-m", "hoid_fsim.cli", "session", str(plan), "--out", str(tmp_path / "out")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    root = tmp_path / "out" / "P02"
    state = json.loads((root / "session.json").read_text())
    order = [o["scenario"] for o in state["order"]]
    row = balanced_latin_square(2)[1]  # participant P02 -> row 1
    conds = [str(tmp_path / "short.toml"), str(tmp_path / "ti.toml")]
    assert order == [str(tmp_path / "ti.toml"), *[conds[j] for j in row]]
    assert state["complete"] and len(state["runs"]) == 3
    for o in state["order"]:
        f = root / o["folder"]
        assert (f / "recording.csv").is_file() and (f / "bus.jsonl").is_file()
        assert state["runs"][o["folder"]]["reason"] == "complete"
        assert state["runs"][o["folder"]]["rms_e"] > 0
    # started again: nothing left to do, nothing re-run
    mtime = (root / state["order"][0]["folder"] / "bus.jsonl").stat().st_mtime
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and "3 of 3 runs already complete" in p.stderr
    assert (root / state["order"][0]["folder"] / "bus.jsonl").stat().st_mtime == mtime
    # and the report reads the whole session folder
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "report",
            str(root),
            "--out",
            str(tmp_path / "rep"),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    js = json.loads(p.stdout)
    assert js["table4"]["push"]["all"]["sum"] == 3
    # PCUSUM reads its own slower estimator: the report runs it again on the recorded e, u
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "hoid_fsim.cli",
            "report",
            str(root),
            "--out",
            str(tmp_path / "rep2"),
            "--json",
            "--detect",
            "PCUSUM,CUSUM",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    t4 = json.loads(p.stdout)["table4"]
    assert t4["PCUSUM"]["all"]["sum"] == 3 and t4["CUSUM"]["all"]["sum"] == 3


@pytest.mark.slow
def test_report_reads_what_run_writes(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "hoid_fsim.cli", "run", "tv12f-t5", "--engine", "native", "--out",
         str(tmp_path / "tv12f-t5"), "--json", "--detect", "LOOP,CUSUM"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    s = json.loads(run.stdout)
    for arg in (tmp_path, tmp_path / "tv12f-t5" / "recording.csv"):  # the folder, or the file itself
        p = subprocess.run(
            [sys.executable, "-m", "hoid_fsim.cli", "report", str(arg), "--out", str(tmp_path / "rep")],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert p.returncode == 0, p.stderr
        assert "LOOP" in p.stdout and "CUSUM" in p.stdout
    ev = json.loads((tmp_path / "rep" / "report.json").read_text())
    row = ev["runs"][0]
    assert row["M"] == s["M"] and row["t"]["LOOP"] == s["detections"]["LOOP"]  # one time origin
    assert row["labels"]["LOOP"] == "TP" and ev["table4"]["LOOP"]["TV"]["TP"] == 1
    empty = subprocess.run([sys.executable, "-m", "hoid_fsim.cli", "report", str(tmp_path / "rep")],
                           capture_output=True, text=True, timeout=60)  # fmt: skip
    assert empty.returncode == 2 and "no recordings in" in empty.stderr
