"""``python -m swingdamp.sim`` as a child process on loopback: started, its banner read, stopped by pid.
The one helper the demo and the tests start the plant with."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]  # src/swingdamp/sim/process.py: the checkout (scenarios/, flightplans/)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _die_with_parent() -> None:
    """In the child, before exec (Linux): SIGTERM when the process that started it ends. A test
    killed by its timeout (pytest-timeout's thread method ends the process at once) or a demo
    killed outright would otherwise leave the plant streaming at 10x to nobody, a fifth of a
    core for as long as the machine runs (seen: 80 minutes)."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


class PlantProcess:
    """``python -m swingdamp.sim --speed SPEED`` with ``args``, started at once; its first line (the
    banner) must contain ``ready``. Use as a context manager; :meth:`stop` ends it."""

    def __init__(self, *args: str, speed: float = 10.0, ready: str = "swingdamp sim:"):
        self.command = [sys.executable, "-m", "swingdamp.sim", "--speed", str(speed), *args]
        env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
        self.proc = subprocess.Popen(self.command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env, preexec_fn=_die_with_parent)
        self.banner = self.proc.stdout.readline().strip()
        if ready not in self.banner:
            err = self.proc.stderr.read()
            self.proc.wait(10)
            raise RuntimeError(f"the plant did not start: {self.banner} {err.strip()}".strip())

    def stop(self) -> tuple[int, str]:
        """SIGTERM, then SIGKILL after 10 s; returns (exit code, what it printed)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        return self.proc.returncode, out + err

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class SimProcess(PlantProcess):
    """``python -m swingdamp.sim`` bound to 127.0.0.1:<free port>, sending to ``client_port``; ``args``
    are more command-line options (scenario, payload). Use as a context manager."""

    def __init__(self, client_port: int, *args: str, speed: float = 10.0):
        self.port = free_udp_port()
        super().__init__("--bind", f"127.0.0.1:{self.port}", "--target", f"127.0.0.1:{client_port}", *args,
                         speed=speed, ready="listening on udp")
