"""`python -m swingdamp.sim` / `swingdamp sim` as a user meets it: banner, bad input, Ctrl-C."""

import os
import signal
import subprocess
import sys

from tests.sim_process import MavClient
from swingdamp.sim.process import ROOT, SimProcess


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "swingdamp.sim", *args], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "src")}, timeout=60)


def test_bad_input_is_refused_before_anything_starts(tmp_path):
    r = run_cli("--cable-length", "-1")
    assert r.returncode == 2 and "--cable-length: must be > 0" in r.stderr and "listening" not in r.stdout
    bad = tmp_path / "s.toml"
    bad.write_text("[payload]\nmas_kg = 1\n")
    r = run_cli("--scenario", str(bad))
    assert r.returncode == 2 and "payload.mas_kg: unknown key" in r.stderr
    r = run_cli("--wind", "2,0")
    assert r.returncode == 2 and "--wind" in r.stderr
    r = run_cli("--bind", "nowhere")
    assert r.returncode == 2 and "--bind: expected HOST:PORT" in r.stderr


def test_banner_and_ctrl_c_exit_cleanly():
    c = MavClient()
    sim = SimProcess(c.port, "--payload-mass", "0.3", "--cable-length", "2", speed=5.0)
    assert f"127.0.0.1:{sim.port}" in sim.banner and f"127.0.0.1:{c.port}" in sim.banner
    assert "0.3 kg on 2.0 m" in sim.banner
    c.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0)
    sim.proc.send_signal(signal.SIGINT)
    out, err = sim.proc.communicate(timeout=10)
    assert sim.proc.returncode == 0 and "stopped at vehicle time" in out and "Traceback" not in err
    c.close()


def test_swingdamp_sim_is_the_same_command():
    r = subprocess.run([sys.executable, "-m", "swingdamp.cli", "sim", "--speed", "20", "--duration", "0.5",
                        "--bind", "127.0.0.1:0"], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert r.returncode == 0 and "swingdamp sim: listening on udp 127.0.0.1:" in r.stdout
    assert "stopped at vehicle time 0.50 s" in r.stdout
