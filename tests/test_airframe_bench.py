"""The airframe table of ``hoid-fsim benchmark --airframe``: its scoring rules on made-up
detections, then a small configuration flown for real (JSBSim, the paper pilots of seed 301)."""

import json

import numpy as np
import pytest

from hoid_fsim.experiment import airframe_bench as ab
from hoid_fsim.experiment import flights as fl
from hoid_fsim.experiment.benchmark_report import airframe_rows, write_airframe


def _job(t_d, t_alarm, bounds, scenario="c172-rss-sas-off"):
    return {"scenario": scenario, "seed": 1, "event": 45.0, "t_d": {"X": t_d}, "t_alarm": {"X": t_alarm},
            "bounds": bounds, "max_abs_e": 1.0}  # fmt: skip


def test_an_airframe_event_counts_when_its_onset_is_within_15_s_after_it():
    nan = np.nan
    jobs = [_job([nan, 44.0, 46.0], [nan, 45.0, 48.0], [2.0, 4.0]), _job([61.0, 59.9], [62.0, 61.9], [3.0])]
    row = ab.per_run_row(jobs, "X")
    assert row["flights"] == 5 and row["in_window"] == 2 and row["before"] == 1  # 44 before; 61 late
    assert row["lag_median"] == pytest.approx(np.median([1.0, 14.9]))
    assert row["delay_median"] == pytest.approx(np.median([3.0, 16.9]))
    assert row["bound"] == 3.0 and row["ratio_to_bound"] == pytest.approx(row["delay_median"] / 3.0)
    none = ab.per_run_row([_job([nan, 70.0], [nan, 71.0], [], scenario="c172-rss-steady")], "X")
    assert none["in_window"] == 0 and none["bound"] is None and none["ratio_to_bound"] is None


def test_a_cycle_flights_changes_are_its_events_each_a_fast_change():
    sc = fl.flight_scenario("c172-rss-cycle", 301)
    assert sc.ce is None and sc.duration == pytest.approx(fl.AIRFRAME_CYCLE_S, abs=1.0)
    from hoid_fsim.task.expect import change_times

    ch = np.array(change_times(sc))
    assert ch.size >= 8 and np.all(np.diff(ch) >= 90.0)
    z, fast = np.zeros((1, 10)), np.ones(ch.size, bool)
    f = fl.Flight("c172-rss-cycle", z, z, 0.01, ch, fast, [], np.ones(1))
    # the first change alarmed 12 s after it (within 15 s, not 10), the second twice, one false
    s = fl.score(f, [[(ch[0] + 1.0, ch[0] + 12.0), (ch[1] + 2.0, ch[1] + 3.0), (ch[1] + 4.0, ch[1] + 6.0),
                      (ch[2] + 40.0, ch[2] + 41.0)]]).summary()  # fmt: skip
    assert s["changes"] == ch.size and s["fast_within_10s"] == pytest.approx(100.0 / ch.size)
    assert s["within_15s"] == pytest.approx(200.0 / ch.size) and s["within_10s"] == pytest.approx(
        100.0 / ch.size
    )
    assert s["hours"]["c172-rss-cycle"] > 0 and s["false_per_hour_c172-rss-cycle"] > 0


@pytest.mark.slow
def test_the_airframe_benchmark_flies_jsbsim_and_writes_its_table(tmp_path, monkeypatch):
    # a small configuration: one event, one control flight, one 120 s cycle; every part is real
    monkeypatch.setattr(ab, "EVENTS", ("c172-rss-sas-off",))
    monkeypatch.setattr(ab, "CONTROLS", ("c172-rss-steady",))
    monkeypatch.setattr(fl, "AIRFRAME_FLIGHTS", {"c172-rss-cycle": "c172-rss-cycle-1h"})
    monkeypatch.setattr(fl, "AIRFRAME_CYCLE_S", 120.0)  # one change, at 60 s
    done = []
    # jobs=1: in this process, where the monkeypatched settings hold
    r = ab.run_airframe_benchmark([301], ("GLR", "LOOP"), jobs=1, progress=lambda d, n: done.append((d, n)))
    assert done[-1] == (3, 3)
    table, paths = write_airframe(r, tmp_path)
    ev, ctl = table["per_run"]["c172-rss-sas-off"], table["per_run"]["c172-rss-steady"]
    assert ev["GLR"]["flights"] == ctl["GLR"]["flights"] == 8
    assert 1.0 < ev["GLR"]["bound"] < 10.0 and ctl["GLR"]["bound"] is None
    assert list(table["flights"]) == ["c172-rss-cycle"]
    for n in ("GLR", "LOOP"):
        s = table["flights"]["c172-rss-cycle"][n]
        assert s["changes"] == 8 and s["hours"]["c172-rss-cycle"] == pytest.approx(8 * 120 / 3600, rel=0.01)
        assert s["false_per_hour"] == s["false_per_hour_c172-rss-cycle"]
        assert s["bound"] is not None and 0.5 < s["bound"] < 10.0
        if n == "LOOP":  # it finds most of the relaxed airframe's changes within 30 s
            assert s["ratio_to_bound"] == pytest.approx(s["delay_median_fast"] / s["bound"])
    runs, flights = airframe_rows(r, table)
    assert [c[0] for c in runs] == ["c172-rss-sas-off"] * 2 + ["c172-rss-steady"] * 2 and len(flights) == 2
    js = json.loads(paths[1].read_text())
    assert js["seeds"] == [301] and js["table"]["per_run"]["c172-rss-sas-off"]["LOOP"]["flights"] == 8
    assert "## The airframe" in paths[0].read_text() and paths[2].stat().st_size > 10_000
