"""The companion as on a small companion computer: ``swingdamp fly`` confined by
``../shared/tools/slow-cpu`` to the share of one core that makes it as slow as a machine whose
reference loop takes ``like`` seconds, against the built-in plant (not confined) over UDP, with
optional busy-loop processes competing at the same priority. Used by the slow-machine test tier
and ``benchmarks/realtime.py``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from swingdamp.sim.process import ROOT, SimProcess, free_udp_port

SLOW_CPU = ROOT.parent / "shared" / "tools" / "slow-cpu"


def reference_loop_s() -> float:
    """This machine's time for slow-cpu's reference loop (pure Python, ``s += i`` 1e7 times at
    module level, as ``slow-cpu --measure`` runs it: in a function the loop is faster)."""
    r = subprocess.run([str(SLOW_CPU), "--measure"], capture_output=True, text=True, timeout=120, check=True)
    return float(r.stdout.split(":")[1].split()[0])


def slow_cpu_unavailable() -> str | None:
    """Why the companion cannot be confined here (None when it can)."""
    if not SLOW_CPU.exists():
        return f"{SLOW_CPU} is not here (the shared tools sit beside the repository)"
    if os.geteuid() != 0:
        return "slow-cpu needs root (it writes a cgroup CPU quota)"
    r = subprocess.run([str(SLOW_CPU), "0.5", "true"], capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        return f"slow-cpu cannot confine a command here: {r.stderr.strip() or r.returncode}"
    return None


def confine_prefix(share: float) -> list[str]:
    """The command prefix that confines what follows to ``share`` of one core, on one core (the
    last), as slow-cpu's "share of one core" means: the companion's worker process then shares
    that core with the loop, as on a single slow core, instead of draining the group's quota
    from the other core while the loop waits (measured: 30-680 ms stalls unpinned, <= 22 ms pinned)."""
    pin = ["taskset", "-c", str(os.cpu_count() - 1)] if shutil.which("taskset") and (os.cpu_count() or 1) > 1 else []
    return [*pin, str(SLOW_CPU), f"{share:.4f}"]


@dataclass
class ConfinedFlight:
    returncode: int
    stdout: str
    stderr: str
    share: float  # of one core the companion had
    summary: dict | None  # the --json summary, if it printed one

    def said(self) -> str:
        """What the companion said (its lines, without the progress and the JSON)."""
        return "\n".join(line for line in self.stdout.splitlines() if not line.startswith(("[", "{")))


def fly_confined(plan: Path, out: Path, like_s: float = 3.0, speed: float = 1.0, busy: int = 0,
                 timeout_s: float = 1800.0, sim_args: tuple[str, ...] = (),
                 reference_s: float | None = None) -> ConfinedFlight:
    """Fly ``plan`` with the companion confined to the share of one core of a ``like_s`` machine
    (by this machine's reference loop ``reference_s``, measured here before anything else starts
    when not given), the plant at ``speed``, and ``busy`` busy-loop processes running meanwhile."""
    share = min(1.0, (reference_loop_s() if reference_s is None else reference_s) / like_s)
    busy_procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    try:
        client_port = free_udp_port()
        with SimProcess(client_port, *sim_args, speed=speed):
            cmd = [*confine_prefix(share), sys.executable, "-m", "swingdamp.cli", "fly", "--plan", str(plan),
                   "--connect", f"udpin://127.0.0.1:{client_port}", "--out", str(out), "--json"]
            r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, env=env)
    finally:
        for p in busy_procs:
            p.kill()
            p.wait()
    summary = None
    lines = r.stdout.strip().splitlines()
    if lines and lines[-1].startswith("{"):
        summary = json.loads(lines[-1])
    return ConfinedFlight(r.returncode, r.stdout, r.stderr, share, summary)
