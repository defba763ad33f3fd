"""The README's main job: `swingdamp demo` flies identification, fit and the three damping
flights against the plant it starts, and reports the comparison (DESIGN.md section 8)."""

import json
import math
import os
import subprocess
import sys

from swingdamp.sim.process import ROOT


def test_demo_runs_the_whole_job(tmp_path):
    r = subprocess.run([sys.executable, "-m", "swingdamp.cli", "demo", "--out", str(tmp_path), "--json",
                        "--payload-mass", "0.3", "--cable-length", "2.0"], cwd=ROOT, capture_output=True,
                       text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    said = "\n".join(line for line in r.stdout.splitlines() if not line.startswith(("[", "{")))
    assert r.returncode == 0, said[-4000:] + r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["status"] == "ok"
    # the speed factor it chose, and why; the loop's own figures per stage, and in the final lines
    assert "x keeps them within" in r.stdout and "loop stall max ms:" in r.stdout
    loop = summary["loop"]
    assert {"identification", "fitting", "designing", "damping", "overall"} <= set(loop)
    assert loop["overall"]["lag_sampled"] and math.isfinite(loop["damping"]["cpu_us_per_tick"])
    assert 'id="loop"' in (tmp_path / "report.html").read_text()  # and in the report
    assert "first step, figures of merit" in r.stdout and "swing < 1 deg after" in r.stdout
    c = summary["controllers"]
    assert set(c) == {"PID", "LQR", "MPC"}
    for name in ("LQR", "MPC"):
        figures = c[name]
        for key in ("swing_settling_s", "swing_periods", "overshoot", "steady_state_error", "peak_theta_deg",
                    "compute_p99_us"):
            assert figures[key] is not None and math.isfinite(figures[key]), (name, key)
        # DESIGN.md section 8: LQR and MPC stop the swing within two or three cycles where PID does not. Not
        # a lower peak: the MPC's transfer swings the payload on purpose and stops it on arrival (its peaks
        # 8.3-9.8 deg against PID's 9.2-11.4 in five runs over UDP, once above PID's; periods 0.6-1.2 against
        # PID's 3.7-6.3)
        assert figures["swing_periods"] <= 3.0 and figures["swing_periods"] < c["PID"]["swing_periods"], name
    assert c["LQR"]["peak_theta_deg"] < c["PID"]["peak_theta_deg"]  # the LQR damps through the transfer too
    for f in ("identification.csv", "model-dmdc.json", "model-greybox.json", "damping-PID.csv", "damping-LQR.csv",
              "damping-MPC.csv"):
        assert (tmp_path / f).exists(), f
