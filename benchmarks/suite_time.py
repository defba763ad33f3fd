"""The test suite's wall time (issue 27 targets: ``make test`` <= 5 minutes where the plant alone
runs 80x, <= 15 on a slow 2-core machine; ``make test-fast`` <= 2 minutes).

Prints the plant's own speed first (``benchmarks/plant_speed.py``'s figure, one run, to read the
minutes against the issue's 80x), then, with ``--tiers unit,lockstep,...``, runs each of those
tiers alone as the Makefile states it (``make -s test-TIER``: unit and lockstep over the
pytest-xdist workers, udp and external one test at a time) and prints its wall time, exit code
and pytest's closing line; then times ``make test`` itself (the udp and external tiers one test at
a time with the unit and lockstep tiers beside them at idle priority: its time is about the
longer of the two, not their sum). The last line is ``make test minutes: X``. ``--save DIR``
keeps each run's output; ``--cpu`` records every test's CPU time (tests/conftest.py's
``$SWINGDAMP_TEST_CPU``) and prints each tier's sum and the dearest tests: unlike wall time, it
hardly depends on the machine's load, and over two cores it bounds the suite's wall time. Run it on a quiet machine: the udp tier is paced by the wall clock.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

TIERS = ("unit", "lockstep", "udp", "external")


def run(target: str, save: Path | None = None, cpu_file: Path | None = None) -> tuple[float, int, str]:
    """``make -s TARGET`` in the repository: (wall s, exit code, pytest's closing line); its whole
    output in ``save/TARGET.txt`` when given; every test's CPU seconds appended to ``cpu_file``
    when given (tests/conftest.py's $SWINGDAMP_TEST_CPU)."""
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    if cpu_file is not None:
        env["SWINGDAMP_TEST_CPU"] = str(cpu_file)
    proc = subprocess.run(["make", "-s", "--no-print-directory", target], cwd=ROOT, capture_output=True, text=True,
                          env=env)
    wall = time.perf_counter() - t0
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
        (save / f"{target}.txt").write_text(proc.stdout + proc.stderr)
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines()
             if re.search(r"\d+ (passed|failed|error|skipped|deselected)", ln)]
    if proc.returncode not in (0, 5):
        sys.stderr.write((proc.stdout + proc.stderr)[-3000:])
    return wall, proc.returncode, "; ".join(ln.strip("= ") for ln in lines) or "(no summary line)"


def plant_speed() -> float:
    """The plant's real-time factor in-process, one 200 s run (benchmarks/plant_speed.py)."""
    from benchmarks.plant_speed import one_run
    from swingdamp.sim.params import Scenario
    from swingdamp.sim.plant import Plant

    Plant(Scenario()).advance(1.0)  # JIT warm-up
    return one_run()


def cpu_report(path: Path, top: int = 12) -> list[str]:
    """Lines: each tier's CPU seconds (its tests', the children they waited for included) and
    wall seconds summed over its tests, then the ``top`` dearest tests by CPU. CPU time is what
    the two cores share out in ``make test``: its wall time is at least their sum over 2."""
    rows = []
    for line in path.read_text().splitlines():
        nodeid, tier, cpu, wall = line.split("\t")
        rows.append((nodeid, tier, float(cpu), float(wall)))
    out = []
    for tier in TIERS:
        mine = [r for r in rows if r[1] == tier]
        if mine:
            out.append(f"cpu {tier:9s} {sum(r[2] for r in mine):7.0f} s over {len(mine)} tests "
                       f"(their wall times sum to {sum(r[3] for r in mine):.0f} s)")
    total = sum(r[2] for r in rows)
    out.append(f"cpu all       {total:7.0f} s: at least {total / 2 / 60:.1f} min on two cores")
    for nodeid, tier, cpu, wall in sorted(rows, key=lambda r: -r[2])[:top]:
        out.append(f"  {cpu:6.1f} s cpu {wall:6.1f} s wall  {tier:8s} {nodeid}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tiers", default="", help="comma-separated tiers to time alone first (default: none)")
    ap.add_argument("--save", type=Path, help="keep each run's whole output in this folder (with PYTEST_ARGS="
                                              "--durations=0: every test's time)")
    ap.add_argument("--cpu", action="store_true", help="record every test's CPU time in make test and print "
                                                       "each tier's sum and the dearest tests before the last line")
    args = ap.parse_args()
    tiers = [t.strip() for t in args.tiers.split(",") if t.strip()]
    bad = [t for t in tiers if t not in TIERS]
    if bad:
        ap.error(f"unknown tier(s) {', '.join(bad)}: choose from {', '.join(TIERS)}")
    print(f"plant alone: {plant_speed():.1f}x real time", flush=True)
    failed = False
    for tier in tiers:
        wall, code, summary = run(f"test-{tier}", args.save)
        failed |= code not in (0, 5)
        print(f"{tier:9s} {wall / 60:6.2f} min  (exit {code}; {summary})", flush=True)
    cpu_file = None
    if args.cpu:
        cpu_file = Path(tempfile.mkdtemp(prefix="suite-cpu-")) / "cpu.tsv"
    wall, code, summary = run("test", args.save, cpu_file)
    failed |= code != 0
    print(f"make test  {wall / 60:6.2f} min  (exit {code}; {summary})")
    if cpu_file is not None and cpu_file.exists():
        print("\n".join(cpu_report(cpu_file)))
    print(f"make test minutes: {wall / 60:.1f}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
