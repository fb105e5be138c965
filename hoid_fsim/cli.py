"""``hoid-fsim``: the command line (thin: parse, call, print)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .detect.names import BUS_DETECT, DEFAULT_DETECT, NAMES, parse_names
from .params import ESTIMATORS, LAMBDA, NK, PARAMS
from .pilot.names import BENCHMARK_SEEDS as BENCH_SEEDS
from .pilot.names import DEFAULT_VARIANT, VARIANT_NAMES


def _err(msg: str) -> int:
    print(f"hoid-fsim: error: {msg}", file=sys.stderr)
    return 2


def cmd_run(a) -> int:
    from .experiment.single import format_summary, run_scenario
    from .task.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(a.scenario)
    except ScenarioError as exc:
        return _err(str(exc))
    if sc.engine == "airframe" and a.engine not in (None, "airframe"):
        return _err(f"{sc.path}: an airframe scenario runs on its own engine, not --engine {a.engine}")
    factory = None
    if not a.no_monitor:
        from .monitor import monitor_factory

        try:
            factory = monitor_factory(
                nk=a.nk, lam=a.lam, detectors=parse_names(a.detect), estimator=a.estimator
            )
        except ValueError as exc:
            return _err(str(exc))
    try:
        res = run_scenario(
            sc, subject=a.subject, seed=a.seed, engine=a.engine, monitor_factory=factory, variant=a.population
        )
    except (ValueError, RuntimeError) as exc:
        return _err(str(exc))
    if a.out:
        paths = res.write(Path(a.out))
        res.summary["files"] = [str(p) for p in paths]
        (Path(a.out) / "summary.json").write_text(json.dumps(res.summary, indent=2) + "\n")
    if a.json:
        print(json.dumps(res.summary))
    else:
        print(format_summary(res.summary))
        if a.out:
            print(f"  wrote {', '.join(res.summary['files'])}")
    return 0


def _expand_inputs(items: list[str]) -> list[Path]:
    out: list[Path] = []
    for it in items:
        p = Path(it)
        out.extend(sorted(p.rglob("*.csv")) if p.is_dir() else [p])
    return out


def _forcing_of(cols: dict, estimator: str):
    """The forcing frequencies the IV needs, from the recording's ``ft`` column (None for RLS)."""
    if estimator != "iv":
        return None
    if "ft" not in cols:
        raise ValueError("the iv estimator needs the forcing function: a column ft (or use --estimator rls)")
    from .ident.iv import forcing_frequencies

    return forcing_frequencies(cols["t"], cols["ft"])


def cmd_identify(a) -> int:
    from .detect.registry import detect_on_traces, reference_from_traces
    from .ident.replay import TRACE_COLUMNS, identify_arrays
    from .monitor import parse_nk
    from .recording import RecordingError, read_recording, write_columns

    try:
        nk = parse_nk(a.nk)
        names = parse_names(a.detect) if a.detect else []
    except ValueError as exc:
        return _err(str(exc))
    reference = None
    if any(n.startswith("TICA") for n in names):
        if not a.reference:
            return _err("TICA detectors need --reference FILE... (time-invariant runs of the pilot)")
        try:
            refs = [read_recording(f) for f in _expand_inputs(a.reference)]
        except RecordingError as exc:
            return _err(f"reference: {exc}")
        try:
            reference = reference_from_traces(
                [
                    identify_arrays(
                        c["t"], c["e"], c["u"], nk=nk, lam=a.lam, dt=dt, estimator=a.estimator,
                        freqs=_forcing_of(c, a.estimator),
                    )[0]
                    for c, dt in refs
                ]
            )  # fmt: skip
        except ValueError as exc:
            return _err(f"reference: {exc}")
    files = _expand_inputs(a.files)
    if not files:
        return _err("no input files (a folder is searched for *.csv)")
    out = Path(a.out) if a.out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    failed = 0
    for f in files:
        try:
            cols, dt = read_recording(f)
        except RecordingError as exc:
            failed += 1
            print(f"hoid-fsim: error: {exc}", file=sys.stderr)
            if a.json:
                print(json.dumps({"file": str(f), "error": str(exc)}))
            continue
        try:
            freqs = _forcing_of(cols, a.estimator)
        except ValueError as exc:
            failed += 1
            print(f"hoid-fsim: error: {f}: {exc}", file=sys.stderr)
            if a.json:
                print(json.dumps({"file": str(f), "error": str(exc)}))
            continue
        tr, s = identify_arrays(
            cols["t"], cols["e"], cols["u"], nk=nk, lam=a.lam, dt=dt, estimator=a.estimator, freqs=freqs
        )
        s = {"file": str(f), **s}
        if names:
            det, alarm = detect_on_traces(
                tr, names, dt, reference, signals=(cols["e"], cols["u"]), nk=nk, lam=a.lam
            )
            rnd = lambda v: None if v is None else round(v, 6)  # noqa: E731
            s["detections"] = {k: rnd(v) for k, v in det.items()}
            s["alarms"] = {k: rnd(v) for k, v in alarm.items()}
            s["time_origin"] = "seconds from the file's first sample"
        if out:
            name = (
                f.stem
                if len(files) == 1 or f.parent == files[0].parent
                else "_".join(f.with_suffix("").parts[-2:])
            )
            dest = out / f"{name}.estimates.csv"
            write_columns(dest, {k: tr[k] for k in TRACE_COLUMNS})
            s["estimates_file"] = str(dest)
        if a.json:
            print(json.dumps(s))
        else:
            m = s["median_last_20s"]
            fmt = lambda v: "-" if v is None else f"{v:.4g}"  # noqa: E731
            print(
                f"{f}: {s['n_samples']} samples, tau {s['tau']:.2f} s;  median of the last 20 s: "
                + "  ".join(f"{k} {fmt(m[k])}" for k in PARAMS)
            )
    return 1 if failed else 0


def cmd_experiment(a) -> int:
    import time

    from tqdm import tqdm

    from .experiment.analysis import analyse
    from .experiment.protocol import run_experiment
    from .experiment.report import write_report

    out = Path(a.out or "out/experiment")
    bar = tqdm(
        total=192 * 2,
        desc="experiment",
        unit="run",
        disable=a.json or not sys.stderr.isatty(),
        file=sys.stderr,
    )

    def progress(done, total, label):
        bar.total = 2 * total
        bar.n = done if label == "simulated" else total + done
        bar.set_postfix_str(label)
        bar.refresh()

    t0 = time.perf_counter()
    d = run_experiment(
        a.seed, engine=a.engine, progress=progress, variant=a.population, estimator=a.estimator
    )
    t1 = time.perf_counter()
    an = analyse(d)
    t2 = time.perf_counter()
    bar.close()
    timing = {"simulate_s": round(t1 - t0, 2), "analyse_s": round(t2 - t1, 2)}
    js = write_report(d, an, out, timing, a.seed)
    timing["report_s"] = round(time.perf_counter() - t2, 2)
    if a.json:
        print(json.dumps(js))
    else:
        v = js["validation"]
        print(
            f"{d.n} runs: simulated + identified {timing['simulate_s']:.1f} s, analysed "
            f"{timing['analyse_s']:.1f} s, report {timing['report_s']:.1f} s -> {out / 'report.md'}"
        )
        for k, s in js["table5"].items():
            print(
                f"  {k:11s} (paper's hyperparameters)  TV12F acc {s['TV12F']['acc']:5.1f} %  "
                f"TV12S acc {s['TV12S']['acc']:5.1f} %  TI FP {s['TI']['FP']}/{s['TI']['sum']}"
            )
        for k, s in v.items():
            print(
                f"  validation {k:26s} all-runs acc {s['all']['acc']:5.1f} %  TI FP "
                f"{s['TI']['FP']}/{s['TI']['sum']}  lag F/S {s['TV12F']['lag_median']} / {s['TV12S']['lag_median']}"  # noqa: E501 (one table row / message)
            )
    return 0


def cmd_benchmark(a) -> int:
    from tqdm import tqdm

    from .experiment.benchmark import LeakError, run_benchmark
    from .experiment.benchmark_report import leak_banner, terminal_table, write

    try:
        variants = [v.strip() for v in a.variants.split(",") if v.strip()]
        seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
        names = parse_names(a.detect)
    except ValueError as exc:
        return _err(str(exc))
    bar = tqdm(
        total=len(variants) * len(seeds),
        desc="benchmark",
        unit="experiment",
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
    )

    def progress(done, total):
        bar.update(done - bar.n)

    try:
        r = run_benchmark(
            variants, seeds, names, jobs=a.jobs, allow_tuned=a.allow_tuned_seeds, progress=progress
        )
    except (LeakError, ValueError) as exc:
        bar.close()
        return _err(str(exc))
    bar.close()
    table, paths = write(r, Path(a.out))
    print(terminal_table(r, table))
    print(f"\n{len(r.jobs)} experiments in {r.wall_s:.0f} s -> {', '.join(map(str, paths))}")
    if r.leaks:
        print(leak_banner(r))
    return 0


def _scenario(arg: str):
    from .task.scenario import load_scenario

    return load_scenario(arg)


def cmd_node(a) -> int:
    """hub / sim / pilot / monitor / recorder."""
    from .bus.session import BusError
    from .nodes import commands
    from .task.scenario import ScenarioError

    try:
        if a.cmd == "hub":
            return commands.run_hub(a)
        if a.cmd == "sim":
            return commands.run_sim(a, _scenario(a.scenario))
        if a.cmd == "pilot":
            return commands.run_pilot(a, _scenario(a.scenario))
        if a.cmd == "monitor":
            return commands.run_monitor(a)
        if a.cmd == "recorder":
            return commands.run_recorder(a)
        if a.cmd == "display":
            return commands.run_display(a)
    except (ScenarioError, BusError, ValueError) as exc:
        return _err(str(exc))
    raise AssertionError(a.cmd)


def cmd_report(a) -> int:
    from .human.report import evaluate, find_recordings, load_run, write_report

    try:
        names = parse_names(a.detect) if a.detect else None
        files = find_recordings(a.recordings)
    except (ValueError, FileNotFoundError) as exc:
        return _err(str(exc))
    if names and any(n.startswith("TICA") for n in names):
        return _err("TICA needs reference runs; report --detect takes the reference-free detectors")
    if not files:
        return _err("no bus.jsonl recordings found")
    runs, failed = [], 0
    for f in files:
        try:
            runs.append(load_run(f, names))
        except (ValueError, OSError) as exc:
            failed += 1
            print(f"hoid-fsim: skipped {f}: {exc}", file=sys.stderr)
    if not runs:
        return _err("no readable recording")
    ev = evaluate(runs)
    out = Path(a.out or "out/report")
    md = write_report(ev, out)
    if a.json:
        print(json.dumps({k: ev[k] for k in ("table3", "table4", "lags")}))
    else:
        t4 = ev["table4"]
        for s in ev["sources"]:
            c = t4[s]["all"]
            print(
                f"{'button push' if s == 'push' else s:>14}: TP {c['TP']} FP {c['FP']} FN {c['FN']} "
                f"TN {c['TN']}  accuracy {c['acc']:.0f} %"
            )
        print(f"report: {md}", file=sys.stderr)
    return 1 if failed else 0


def cmd_session(a) -> int:
    from .human.session import PAPER_PLAN, PlanError, load_plan
    from .nodes.session import run_session

    if a.example:
        print(PAPER_PLAN, end="")
        return 0
    if not a.plan:
        return _err("give a PLAN.toml (or 'paper'; --example prints one)")
    try:
        plan = load_plan(a.plan)
    except PlanError as exc:
        return _err(str(exc))
    out = Path(a.out or "out/sessions")
    runs = plan.runs()
    print(
        f"session: participant {plan.participant}, {len(runs)} runs ({plan.pilot} pilot, "
        f"{'realtime' if plan.is_realtime else 'lockstep'}), Latin-square row {plan.row}, "
        f"recorded under {out / plan.participant}",
        file=sys.stderr,
    )
    try:
        state = run_session(
            plan,
            out,
            no_pause=a.no_pause,
            display_args=a.display_args or (),
            log=lambda m: print(m, file=sys.stderr, flush=True),
        )
    except KeyboardInterrupt:
        return 130
    except RuntimeError as exc:
        return _err(str(exc))
    print(
        json.dumps(
            {
                "participant": plan.participant,
                "complete": state["complete"],
                "runs": len(state["runs"]),
                "folder": str(out / plan.participant),
            }
        )
    )
    return 0 if state["complete"] else 1


def cmd_station(a) -> int:
    from .bus.session import BusError
    from .station.server import run_station

    try:
        return run_station(a)
    except (BusError, ValueError, FileNotFoundError) as exc:
        return _err(str(exc))


def cmd_bridge(a) -> int:
    from .bridge.mavlink import KeyFileError
    from .bridge.node import run_bridge
    from .bus.session import BusError

    try:
        return run_bridge(a)
    except (KeyFileError, BusError, ValueError) as exc:
        return _err(str(exc))


def cmd_stack(a) -> int:
    from .bus.session import BusError
    from .nodes.stack import run_stack
    from .task.scenario import ScenarioError

    try:
        _scenario(a.scenario)  # fail early on a bad file
        out = Path(a.out or "out/stack")
        summ = run_stack(
            a.scenario,
            out,
            seed=a.seed,
            subject=a.subject,
            population=a.population,
            engine=a.engine,
            realtime=a.realtime,
            speed=a.speed,
            station=a.station,
            endpoint=a.listen,
            web=a.web,
            detect=a.detect,
            nk=a.nk,
            lam=a.lam,
            estimator=a.estimator,
            config_dir=Path(a.secure) if a.secure else None,
            bridge_args=_bridge_args(a),
            log=lambda m: print(m, file=sys.stderr),
        )
    except (ScenarioError, BusError, RuntimeError, ValueError) as exc:
        return _err(str(exc))
    except KeyboardInterrupt:
        return 130
    if a.json:
        print(json.dumps(summ, default=str))
        return 0
    sim = summ["sim"]
    print(
        f"{summ['scenario']} over the bus ({summ['mode']}, {summ['engine']}): {sim['samples']} samples "
        f"in {sim['wall_s']:.1f} s, {sim['resent']} displays re-sent"
    )
    for name, td in summ["detections"].items():
        print(f"  {name:14s} t_d = {td:.2f} s   t_alarm = {summ['alarms'][name]:.2f} s")
    if not summ["detections"]:
        print("  no adaptation detected")
    ms = summ.get("monitor_status") or {}
    print(
        f"  monitor: {ms.get('accepted')} samples accepted, missing {ms.get('missing')}, "
        f"rejected {sum((ms.get('rejected') or {}).values())}"
    )
    print(f"  wrote {out / 'bus.jsonl'}, {out / 'recording.csv'}, {out / 'summary.json'}")
    return 0


def cmd_secure_profile(a) -> int:
    from .bus.secure import generate

    files = generate(a.folder, port=a.port)
    print(f"secure profile for a hub on tls/127.0.0.1:{a.port} in {a.folder}:")
    for role, f in files.items():
        print(f"  {role:9s} --config {f}")
    print("keys and passwords are mode 0600; keep the folder private")
    return 0


def _bridge_args(a):
    if not a.bridge:
        return None
    args = ["--mavlink", a.bridge]
    if a.signing_key:
        args += ["--signing-key", a.signing_key]
    if a.tlog:
        args += ["--tlog", a.tlog]
    return args


def _bus_args(p, station=True) -> None:
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint of the hub (default tcp/127.0.0.1:7447; repeatable)",
    )
    p.add_argument("--config", metavar="FILE", help="zenoh config file (JSON5), e.g. a secure profile")
    if station:
        p.add_argument("--station", default="s1", help="station id (default s1)")


def _population_arg(p) -> None:
    p.add_argument(
        "--population",
        default=DEFAULT_VARIANT,
        choices=VARIANT_NAMES,
        help=f"simulated population variant (default {DEFAULT_VARIANT}: calibrated to the "
        "paper's real pilots; clean: the easier first population)",
    )


def _estimator_args(p) -> None:
    """The online estimator's options, the same for every command that runs one."""
    p.add_argument(
        "--nk", default=str(NK), help=f"ARX delay in samples, or 'auto' for the delay bank (default {NK})"
    )
    p.add_argument(
        "--lam", type=float, default=LAMBDA, help=f"RLS forgetting factor (default {LAMBDA}, the paper's)"
    )
    _estimator_arg(p)


def _estimator_arg(p) -> None:
    p.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        default="rls",
        help="rls: the paper's recursive least squares (biased by the remnant); iv: recursive "
        "instrumental variables with forcing-function instruments (unbiased; needs the forcing "
        "function: the scenario's, or an ft column for identify)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hoid-fsim",
        description="Online identification of a pilot's manual control and detection of adaptation.",
    )
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="fly one scenario headless with a simulated pilot and the monitor")
    r.add_argument("scenario", help="scenario file, or the name of an installed one (e.g. tv12f-t5)")
    r.add_argument(
        "--engine",
        choices=("jsbsim", "native"),
        default=None,
        help="CE engine (default: the scenario's, else jsbsim)",
    )
    r.add_argument("--subject", type=int, default=1, help="simulated subject 1-8, 0 = nominal (default 1)")
    r.add_argument("--seed", type=int, default=0, help="seed of the population and the run (default 0)")
    r.add_argument("--out", metavar="DIR", help="write recording.csv, summary.json and run.png here")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    _estimator_args(r)
    r.add_argument("--no-monitor", action="store_true", help="closed loop only, no estimator")
    r.add_argument(
        "--detect",
        default=DEFAULT_DETECT,
        help=f"detectors in the monitor, comma-separated (default {DEFAULT_DETECT})",
    )
    _population_arg(r)
    r.set_defaults(func=cmd_run)

    i = sub.add_parser("identify", help="replay recorded e, u through the online estimator")
    i.add_argument("files", nargs="+", help="CSV files with a header containing t, e, u; or folders")
    _estimator_args(i)
    i.add_argument("--out", metavar="DIR", help="write FILE.estimates.csv per input here")
    i.add_argument("--json", action="store_true", help="one JSON object per input file per line")
    i.add_argument(
        "--detect",
        metavar="NAMES",
        help="detectors to run, comma-separated: PCUSUM, CUSUM, GLR, "
        "MA-Kedot, MA-Ke, TICA-Kedot, TICA-Ke; adds detections (t_d) and alarms (t_alarm)",
    )
    i.add_argument("--reference", nargs="+", metavar="FILE", help="time-invariant runs for TICA")
    i.set_defaults(func=cmd_identify)

    x = sub.add_parser(
        "experiment", help="the paper's whole experiment with simulated subjects, and its report"
    )
    x.add_argument("--seed", type=int, default=0, help="seed of the population and the runs (default 0)")
    x.add_argument("--out", metavar="DIR", help="report folder (default out/experiment)")
    x.add_argument(
        "--engine",
        choices=("native", "jsbsim"),
        default="native",
        help="CE engine (default native: the 192 runs in seconds; jsbsim gives the same numbers to ~1e-12)",
    )
    x.add_argument(
        "--json", action="store_true", help="print the Table-5 analogue and lags as one JSON object"
    )
    _population_arg(x)
    _estimator_arg(x)
    x.set_defaults(func=cmd_experiment)

    b = sub.add_parser(
        "benchmark", help="score the registered detectors over population variants on unseen seeds"
    )
    b.add_argument(
        "--variants",
        default=",".join(VARIANT_NAMES),
        help=f"population variants, comma-separated (default: all, {','.join(VARIANT_NAMES)})",
    )
    b.add_argument(
        "--seeds",
        default=",".join(map(str, BENCH_SEEDS)),
        help=f"seeds, comma-separated (default {','.join(map(str, BENCH_SEEDS))}); a seed that "
        "tuned a detector or calibrated the population is refused",
    )
    b.add_argument("--detect", default=",".join(NAMES), help="detectors (default: every registered one)")
    b.add_argument(
        "--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: one per CPU)"
    )
    b.add_argument(
        "--out", default="out/benchmark", help="folder for benchmark.md, .json, .png (default out/benchmark)"
    )
    b.add_argument(
        "--allow-tuned-seeds",
        action="store_true",
        help="score on tuning seeds anyway, with a warning in every output",
    )
    b.set_defaults(func=cmd_benchmark)

    h = sub.add_parser("hub", help="the bus's zenoh router (default listens on tcp/127.0.0.1:7447 only)")
    h.add_argument("--listen", action="append", metavar="ENDPOINT", help="listen endpoint (repeatable)")
    h.add_argument("--config", metavar="FILE", help="zenoh config file (JSON5)")
    h.add_argument("--connect", action="append", metavar="ENDPOINT", help=argparse.SUPPRESS)
    h.set_defaults(func=cmd_node)

    sm = sub.add_parser("sim", help="node: the scenario's plant and forcing function on the bus")
    sm.add_argument("scenario")
    _bus_args(sm)
    sm.add_argument("--engine", choices=("jsbsim", "native"), default=None)
    mode = sm.add_mutually_exclusive_group()
    mode.add_argument(
        "--lockstep",
        action="store_true",
        default=True,
        help="wait for each stick sample: deterministic (default)",
    )
    mode.add_argument("--realtime", action="store_true", help="pace the loop on the wall clock (100 Hz)")
    sm.add_argument("--speed", type=float, default=1.0, help="realtime: wall-clock speed factor")
    sm.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="P",
        help="realtime: run the loop with SCHED_FIFO priority P (1-99; needs root or CAP_SYS_NICE)",
    )
    sm.add_argument("--periods", metavar="FILE", help="realtime: write every tick period [ms] to FILE")
    sm.add_argument("--retry", type=float, default=0.25, help="lockstep: re-send a display after this many s")
    sm.add_argument("--wait-for", default="pilot", help="nodes to wait for before starting (default pilot)")
    sm.add_argument("--wait-timeout", type=float, default=None, help="give up waiting after this many s")
    sm.set_defaults(func=cmd_node)

    pl = sub.add_parser("pilot", help="node: the simulated pilot answering the display with the stick")
    pl.add_argument("scenario")
    _bus_args(pl)
    pl.add_argument("--subject", type=int, default=1)
    pl.add_argument("--seed", type=int, default=0)
    _population_arg(pl)
    pl.add_argument(
        "--push-after",
        type=float,
        metavar="S",
        help="press the button S seconds after the scenario's CE change (time-varying runs)",
    )
    pl.add_argument(
        "--push-at",
        type=float,
        action="append",
        metavar="T",
        help="press the button at run time T [s] (repeatable; e.g. a false alarm)",
    )
    pl.set_defaults(func=cmd_node)

    dp = sub.add_parser("display", help="node: the compensatory display and the stick, for a human pilot")
    _bus_args(dp)
    dp.add_argument("--snapshot", metavar="FILE.png", help="render one frame offscreen and exit")
    dp.add_argument("--e", type=float, default=0.0, help="--snapshot: the error to show [deg]")
    dp.add_argument("--text", help="--snapshot: a message line, as between runs")
    dp.add_argument(
        "--calibrate",
        action="store_true",
        help="calibrate the stick axis (centre, range, sign) and save it to --calibration",
    )
    dp.add_argument(
        "--calibration",
        metavar="FILE",
        help=f"stick calibration (default {'~/.config/hoid-fsim/stick.json'})",
    )
    dp.add_argument("--axis", type=int, default=1, help="joystick axis for pitch (default 1)")
    dp.add_argument(
        "--button", type=int, default=0, help="joystick button for the detection push (default 0)"
    )
    dp.add_argument(
        "--joystick", type=int, default=0, help="joystick index (default 0; none attached: mouse / keyboard)"
    )
    dp.add_argument("--gain", type=float, default=0.4, help="stick output at full deflection (default 0.4)")
    dp.add_argument(
        "--dead-band", type=float, default=0.02, help="--calibrate: dead band, fraction of the half range"
    )
    dp.add_argument("--rate", type=float, default=100.0, help="stick samples per second (default 100)")
    dp.add_argument("--fps", type=float, default=60.0, help="display frames per second (default 60)")
    dp.add_argument("--size", default="800x600", help="window size WIDTHxHEIGHT (default 800x600)")
    dp.add_argument("--px-per-deg", type=float, default=40.0, help="display scale (default 40 px/deg)")
    dp.add_argument("--max-deg", type=float, default=7.0, help="scale range, +- deg (default 7)")
    dp.set_defaults(func=cmd_node)

    mo = sub.add_parser("monitor", help="node: estimator + detectors for every station on the bus")
    _bus_args(mo, station=False)
    mo.add_argument("--stations", default="*", help="station pattern (default *: every station)")
    mo.add_argument(
        "--detect",
        default=BUS_DETECT,
        help=f"detectors (default {BUS_DETECT}: the capacity figures were measured with "
        "these; PCUSUM adds a second estimator per station)",
    )
    _estimator_args(mo)
    mo.add_argument("--dt", type=float, default=0.01, help="sample time of the streams [s]")
    mo.add_argument("--timeout", type=float, default=1.0, help="stream-lost alert after this many s")
    mo.add_argument("--estimate-every", type=int, default=1, help="publish every Nth estimate")
    mo.set_defaults(func=cmd_node)

    rc = sub.add_parser("recorder", help="node: every key of a station to OUT/bus.jsonl")
    _bus_args(rc)
    rc.add_argument("--out", default="out/recording", help="folder (default out/recording)")
    rc.add_argument("--exit-on-end", action="store_true", help="stop after the run's end event")
    rc.add_argument("--drain", type=float, default=0.5, help="seconds to keep recording after the end")
    rc.set_defaults(func=cmd_node)

    st = sub.add_parser("stack", help="hub, sim, pilot, monitor and recorder as processes, for one run")
    st.add_argument("scenario")
    st.add_argument("--out", metavar="DIR", help="default out/stack")
    st.add_argument("--seed", type=int, default=0)
    st.add_argument("--subject", type=int, default=1)
    _population_arg(st)
    st.add_argument("--engine", choices=("jsbsim", "native"), default=None)
    st.add_argument("--realtime", action="store_true", help="wall-clock loop instead of lockstep")
    st.add_argument("--speed", type=float, default=1.0, help="--realtime: wall-clock speed factor")
    st.add_argument(
        "--web",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="also start the monitoring station (default 127.0.0.1:8765)",
    )
    st.add_argument("--station", default="s1")
    st.add_argument("--listen", metavar="ENDPOINT", help="hub endpoint (default: a free port on 127.0.0.1)")
    st.add_argument(
        "--detect", default=DEFAULT_DETECT, help=f"the monitor's detectors (default {DEFAULT_DETECT})"
    )
    _estimator_args(st)
    st.add_argument("--secure", metavar="DIR", help="a secure profile from 'hoid-fsim secure-profile DIR'")
    st.add_argument(
        "--bridge",
        nargs="?",
        const="udpout:127.0.0.1:14550",
        metavar="MAVLINK",
        help="also run the MAVLink bridge (default udpout:127.0.0.1:14550)",
    )
    st.add_argument("--signing-key", metavar="FILE", help="bridge: MAVLink 2 signing passphrase file")
    st.add_argument("--tlog", metavar="FILE", help="bridge: write a tlog of everything sent")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_stack)

    se = sub.add_parser(
        "session", help="run a participant through a plan of runs (training, Latin-square blocks)"
    )
    se.add_argument("plan", nargs="?", metavar="PLAN.toml", help="the plan ('paper': the seed paper's)")
    se.add_argument("--out", metavar="DIR", help="sessions folder (default out/sessions)")
    se.add_argument("--no-pause", action="store_true", help="do not pause between runs")
    se.add_argument("--example", action="store_true", help="print an example plan and exit")
    se.add_argument(
        "--display-args",
        nargs=argparse.REMAINDER,
        help="the rest of the line goes to the display node (e.g. --calibration FILE)",
    )
    se.set_defaults(func=cmd_session)

    rp = sub.add_parser("report", help="button pushes and detectors on recorded runs (Tables 3-4, lags)")
    rp.add_argument(
        "recordings",
        nargs="+",
        metavar="RECORDING",
        help="recorder files (bus.jsonl) or folders searched for them",
    )
    rp.add_argument("--out", metavar="DIR", help="report folder (default out/report)")
    rp.add_argument(
        "--detect",
        metavar="NAMES",
        help="run these detectors again on the recorded e, u (default: the monitor's alerts)",
    )
    rp.add_argument("--json", action="store_true", help="print Tables 3-4 and the lags as one JSON object")
    rp.set_defaults(func=cmd_report)

    sn = sub.add_parser("station", help="the experimenter's live monitoring station, in the browser")
    _bus_args(sn, station=False)
    sn.add_argument(
        "--listen",
        default="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="web address (default 127.0.0.1:8765; another host requires a token)",
    )
    sn.add_argument("--token", help="access token (generated when bound beyond loopback)")
    sn.add_argument("--stations", default="*", help="station pattern (default *: all)")
    sn.add_argument(
        "--replay",
        metavar="RECORDING",
        help="play a recorder file (bus.jsonl or its folder) instead of the bus",
    )
    sn.add_argument("--speed", type=float, default=1.0, help="--replay: speed factor (1-10 typical)")
    sn.add_argument("--loop", action="store_true", help="--replay: start again at the end")
    sn.add_argument(
        "--fps", type=float, default=25.0, help="frames pushed to browsers per second (default 25)"
    )
    sn.add_argument("--history", type=float, default=60.0, help="seconds kept per station (default 60)")
    sn.add_argument(
        "--decimate",
        type=int,
        default=4,
        help="send every Nth sample to browsers (default 4: 25 points/s; pushes and alerts are never dropped)",  # noqa: E501 (one table row / message)
    )
    sn.set_defaults(func=cmd_station)

    br = sub.add_parser("bridge", help="node: alerts and estimates to ground stations over MAVLink 2")
    _bus_args(br)
    br.add_argument(
        "--mavlink",
        default="udpout:127.0.0.1:14550",
        help="MAVLink link (default udpout:127.0.0.1:14550, QGroundControl / MAVProxy's port)",
    )
    br.add_argument(
        "--signing-key",
        metavar="FILE",
        help="sign MAVLink 2: FILE holds a passphrase, its SHA-256 is the key "
        "(MAVProxy: 'signing key PASSPHRASE')",
    )
    br.add_argument("--tlog", metavar="FILE", help="append every packet sent to this tlog")
    br.add_argument("--rate", type=float, default=4.0, help="NAMED_VALUE_FLOAT sets per second (default 4)")
    br.add_argument("--debug-array", action="store_true", help="also send DEBUG_FLOAT_ARRAY 'hoid_est'")
    br.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    br.add_argument("--compid", type=int, default=191, help="component id (default 191, onboard computer)")
    br.set_defaults(func=cmd_bridge)

    sp = sub.add_parser(
        "secure-profile",
        help="write TLS certificates, passwords, ACL and zenoh "
        "configs for a secure bus (one --config file per role)",
    )
    sp.add_argument("folder")
    sp.add_argument("--port", type=int, default=7448, help="the hub's TLS port (default 7448)")
    sp.set_defaults(func=cmd_secure_profile)
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    _stack_dumps_on_sigusr1()
    return a.func(a)


def _stack_dumps_on_sigusr1() -> None:
    """``kill -USR1 PID`` prints every thread's Python stack to stderr and carries on (needs no
    GIL, so it works on a node that is stuck): what to send a node that does not stop."""
    import faulthandler
    import signal

    if hasattr(signal, "SIGUSR1") and sys.stderr is not None:
        try:
            faulthandler.register(signal.SIGUSR1, all_threads=True)
        except (ValueError, OSError, RuntimeError):  # stderr has no file descriptor
            pass


if __name__ == "__main__":
    sys.exit(main())
