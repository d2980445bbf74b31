"""Every time the README states, measured on this machine: ``python benchmarks/readme_times.py``.

Runs each command of the table below as a user would (a fresh process, in a scratch folder, so nothing lands in the
repository), and writes ``benchmarks/results/times.md``: the wall time of each, the machine (CPU model, cores) and
the load average before and after it, so a number is read with the load it was measured under. The long benchmarks
are not rerun: their rows quote the wall time each committed run recorded in its own ``summary.md``.

    python benchmarks/readme_times.py                    # everything (about 20 min on 2 idle cores)
    python benchmarks/readme_times.py --only smoke typo  # some rows; the others are kept from the last table
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "times.md"
PY = sys.executable

#: name -> (command as the README writes it, argv, cwd: "scratch" | "repo", exit status expected)
COMMANDS = {
    "typo": ("python recipes/mmdil.py qurey_rate=0.2", ["recipes/mmdil.py", "qurey_rate=0.2"], "scratch", 1),
    "smoke": ("python recipes/paper_car.py preset=smoke", ["recipes/paper_car.py", "preset=smoke"], "scratch", 0),
    "paper_car": ("python recipes/paper_car.py", ["recipes/paper_car.py"], "scratch", 0),
    "mmdil_pendulum": ("python recipes/mmdil.py env=pendulum", ["recipes/mmdil.py", "env=pendulum"], "scratch", 0),
    "dagger_wheelchair": (
        "python recipes/dagger.py env=wheelchair_static",
        ["recipes/dagger.py", "env=wheelchair_static"],
        "scratch",
        0,
    ),
    "paper_wheelchair": ("python recipes/paper_wheelchair.py", ["recipes/paper_wheelchair.py"], "scratch", 0),
    "collector_overhead": (
        "python benchmarks/collector_overhead.py",
        ["benchmarks/collector_overhead.py"],
        "repo",
        0,
    ),
    "collection_scaling": (
        "python benchmarks/collection_scaling.py",
        ["benchmarks/collection_scaling.py"],
        "repo",
        0,
    ),
    "quick": (
        "python -m pytest -q -m quick",
        ["-m", "pytest", "-q", "-m", "quick", "-p", "no:cacheprovider"],
        "repo",
        0,
    ),
    "suite": ("python -m pytest -q", ["-m", "pytest", "-q", "-p", "no:cacheprovider"], "repo", 0),
}

#: committed benchmark runs whose summary.md records their own wall time
RECORDED = {
    "python benchmarks/label_efficiency.py": "label_efficiency",
    "... --config-name label_efficiency_steps": "label_efficiency_steps",
    "... --config-name label_efficiency_attention (the runs made in the last pass)": "label_efficiency_attention",
    '... --config-name label_efficiency_metaworld "learner_names=[mlp]" (the step-budget rerun)': "label_efficiency_metaworld_steps",
}


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def measure(name: str, scratch: Path) -> dict:
    shown, argv, where, expected = COMMANDS[name]
    argv = list(argv)
    if argv[0].endswith(".py"):
        argv[0] = str(ROOT / argv[0])
    cwd = scratch if where == "scratch" else ROOT
    before = load()
    start = time.perf_counter()
    proc = subprocess.run([PY, *argv], cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    ok = proc.returncode == expected
    if not ok:
        print(
            f"{name}: exit {proc.returncode} (expected {expected})\n{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}",
            file=sys.stderr,
        )
    return {
        "command": f"`{shown}`",
        "wall": f"{wall:.0f} s" if wall >= 10 else f"{wall:.1f} s",
        "load": f"{before} → {load()}",
        "note": ("" if ok else f"exit {proc.returncode}, expected {expected}; ")
        + ("refused, as it must be" if expected else ""),
        "when": time.strftime("%Y-%m-%d"),
    }


def recorded() -> list[dict]:
    rows = []
    for shown, d in RECORDED.items():
        f = ROOT / "benchmarks" / "results" / d / "summary.md"
        m = re.search(r"wall time (\d+) s with (\d+) workers", f.read_text()) if f.exists() else None
        if m:
            rows.append(
                {
                    "command": f"`{shown}`",
                    "wall": f"{int(m.group(1)) / 60:.0f} min",
                    "load": "not recorded (other work beside it)",
                    "note": f"the committed run's own record (benchmarks/results/{d}/summary.md, {m.group(2)} workers)",
                    "when": "",
                }
            )
    return rows


def previous() -> dict:
    """The rows of the last table, by command (for ``--only``)."""
    rows = {}
    if OUT.exists():
        for line in OUT.read_text().splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) == 5 and cells[0].startswith("`"):
                rows[cells[0]] = dict(zip(("command", "wall", "load", "note", "when"), cells))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="+", choices=list(COMMANDS), help="measure these rows, keep the others")
    args = p.parse_args()
    old = previous()
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for name in COMMANDS:
            shown = f"`{COMMANDS[name][0]}`"
            if args.only and name not in args.only:
                if shown in old:
                    rows.append(old[shown])
                continue
            print(f"{name} ...", flush=True)
            rows.append(measure(name, Path(scratch)))
            print(f"  {rows[-1]['wall']} (load {rows[-1]['load']})", flush=True)
    lines = [
        "# Times",
        "",
        f"Written by `python benchmarks/readme_times.py` on {machine()}; no GPU. Each command ran as a fresh process, "
        "one at a time, after the install; load average (1/5/15 min) before → after each. Such timings vary 2–5× "
        "with load.",
        "",
        "| command | wall time | load before → after | note | measured |",
        "|---|---|---|---|---|",
        *(f"| {r['command']} | {r['wall']} | {r['load']} | {r['note']} | {r['when']} |" for r in rows + recorded()),
        "",
    ]
    OUT.write_text("\n".join(lines))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
