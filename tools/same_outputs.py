"""Do two commits behave the same? Runs the same commands from each commit's source tree and
compares what they write, byte for byte: the experiment's JSON, a run's recording and summary,
identify's JSON of that recording, the scenario list and every subcommand's help text. For a
restructuring that should change nothing (not a test: it takes a few minutes and needs git).

    python tools/same_outputs.py [BEFORE [AFTER]]     (defaults: HEAD~1 and the work tree)

Each commit runs from a ``git worktree`` of its own with this interpreter and PYTHONPATH set to
it, so the two share the installed dependencies. Limits: the data folders an editable install
maps into the package (``scenarios/``, ``aircraft/``) come from the installed checkout for both,
so a change to them is not compared; nor is ``run.png``. Exit status 0 when every output is identical,
1 otherwise (the differing files are listed, with a unified diff of the text ones).
"""

from __future__ import annotations

import argparse
import difflib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RUN = ("tv12f-t5", "--seed", "7", "--subject", "3")


def cli(src: Path, *args: str, out: Path | None = None) -> bytes:
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg", COLUMNS="100", NO_COLOR="1")
    env.pop("FORCE_COLOR", None)
    r = subprocess.run(
        [sys.executable, "-P", "-m", "hoid_fsim.cli", *args],
        cwd=out or src,
        env=env,
        capture_output=True,
        timeout=1800,
    )
    if r.returncode != 0:
        raise SystemExit(
            f"{src.name}: hoid-fsim {' '.join(args)} failed ({r.returncode}):\n{r.stderr.decode()}"
        )
    return r.stdout


def outputs(src: Path, work: Path) -> dict[str, bytes]:
    """Every compared output of the tree ``src`` (files written under ``work``)."""
    got: dict[str, bytes] = {}
    t = time.monotonic()
    got["experiment.json"] = cli(src, "experiment", "--seed", "0", "--json", "--out", str(work / "exp"))
    run = work / "run"
    cli(src, "run", *RUN, "--out", str(run))
    for f in ("recording.csv", "summary.json"):
        got[f"run/{f}"] = (run / f).read_bytes()
    got["identify.json"] = cli(
        src, "identify", str(run / "recording.csv"), "--detect", "LOOP-W,CUSUM", "--json"
    )
    got["scenarios.txt"] = cli(src, "scenarios")
    top = cli(src, "--help")
    got["help/hoid-fsim.txt"] = top
    for name in sorted(subcommands(top.decode())):
        got[f"help/{name}.txt"] = cli(src, name, "--help")
    print(f"  {src.name}: {len(got)} outputs in {time.monotonic() - t:.0f} s", flush=True)
    return got


def subcommands(help_text: str) -> list[str]:
    """The subcommand names of the top-level help (the indented word lines under COMMAND)."""
    names = []
    for line in help_text.splitlines():
        parts = line.split()
        if line.startswith("    ") and not line.startswith("     ") and parts and parts[0].isidentifier():
            names.append(parts[0])
    return names


VOLATILE = ("timing", "wall_time_s")  # wall-clock seconds: differ between two runs of one commit


def normal(name: str, data: bytes, work: Path) -> bytes:
    """An output with what legitimately differs between two runs of one commit taken out: its
    own output folder's path, and wall-clock fields; JSON is pretty-printed for a line diff."""
    data = data.replace(str(work).encode(), b"<out>")
    if not name.endswith(".json"):
        return data

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in VOLATILE}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    try:
        return json.dumps(strip(json.loads(data)), sort_keys=True, indent=1).encode()
    except ValueError:
        return data


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", nargs="?", default="HEAD~1")
    ap.add_argument("after", nargs="?", default=None, help="a commit (default: the work tree)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="same-outputs-") as tmp:
        tmp_p = Path(tmp)
        trees = []
        for label, ref in (("before", a.before), ("after", a.after)):
            if ref is None:
                trees.append(REPO)
                continue
            wt = tmp_p / label
            subprocess.run(
                ["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(wt), ref], check=True
            )
            trees.append(wt)
        try:
            print(f"comparing {a.before} with {a.after or 'the work tree'}")
            works = [tmp_p / f"out-{i}" for i in range(2)]
            got = [{k: normal(k, v, w) for k, v in outputs(src, w).items()} for src, w in zip(trees, works)]
        finally:
            for wt in trees:
                if wt != REPO:
                    subprocess.run(
                        ["git", "-C", str(REPO), "worktree", "remove", "--force", str(wt)], check=False
                    )
    before, after = got
    differ = []
    for name in sorted(set(before) | set(after)):
        x, y = before.get(name), after.get(name)
        if x is None or y is None:
            differ.append(name)
            print(f"only in {'after' if x is None else 'before'}: {name}")
            continue
        if x != y:
            differ.append(name)
            print(f"differs: {name}")
            if len(x) < 200_000:
                sys.stdout.writelines(
                    difflib.unified_diff(
                        x.decode(errors="replace").splitlines(True),
                        y.decode(errors="replace").splitlines(True),
                        f"before/{name}",
                        f"after/{name}",
                        n=1,
                    )
                )
    same = len(set(before) & set(after)) - len([n for n in differ if n in before and n in after])
    print(f"{same} outputs identical, {len(differ)} differ")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
