"""The slow-machine tier: a short identification-then-damping mission over real UDP at 1x real
time with the companion (not the plant) confined to the share of one core that makes it as slow
as a companion computer whose slow-cpu reference loop takes 3 s (about four times this
machine's). Skips where the companion cannot be confined (no root, no cgroup, no shared tools).

The issue's targets (longest stall <= 50 ms, tick lateness p99.9 <= 10 ms) are benchmarked by
``benchmarks/realtime.py`` on the whole mission; here the flight must succeed and its longest
stall stay far from PX4's offboard-loss deadline (COM_OF_LOSS_T = 1 s): a quarter of it, so that
the test can fail on a loop that stalls and does not on the quota's own 10 ms of jitter."""

import math

import pytest

from swingdamp.sim.process import ROOT
from tests.slow_machine import fly_confined, slow_cpu_unavailable

pytestmark = [pytest.mark.slow, pytest.mark.slow_machine]


@pytest.fixture(scope="module")
def confined():
    why = slow_cpu_unavailable()
    if why is not None:
        pytest.skip(why)


def short_plan(tmp_path):
    """flightplans/quick_id_then_damp.toml cut to what the slow machine tests: 12 of its 16
    identification steps, and the MPC alone (the heaviest design, the one whose build once lost
    the link; the LQR's is a fraction of it) on one step out and its settling. At 1x that is
    about two minutes of vehicle time instead of four; the whole quick plan, LQR and MPC, is the
    benchmark's (benchmarks/realtime.py --plan flightplans/quick_id_then_damp.toml)."""
    text = (ROOT / "flightplans" / "quick_id_then_damp.toml").read_text()
    text = text.replace("count = 16", "count = 12").replace('controllers = ["LQR", "MPC"]', 'controllers = ["MPC"]')
    text = text.replace("steps = [[1.0, 15.0], [0.0, 12.0]]", "steps = [[1.0, 15.0]]")
    assert "count = 12" in text and 'controllers = ["MPC"]' in text and "steps = [[1.0, 15.0]]" in text
    path = tmp_path / "slow_machine.toml"
    path.write_text(text)
    return path


def test_a_short_mission_at_1x_on_a_slow_companion_computer(confined, tmp_path):
    r = fly_confined(short_plan(tmp_path), tmp_path / "run", like_s=3.0, speed=1.0)
    assert r.returncode == 0 and r.summary is not None, r.said()[-3000:] + r.stderr[-2000:]
    assert r.summary["status"] == "ok", r.said()[-3000:]
    loop = r.summary["loop"]
    overall = loop["overall"]
    stalls = {k: round(v["stall_max_ms"] or 0.0, 1) for k, v in loop.items()}
    assert overall["lag_sampled"] and overall["stall_max_ms"] <= 250.0, (stalls, r.share)
    for stage in ("identification", "fitting", "designing", "damping"):
        assert stage in loop and math.isfinite(loop[stage]["stall_max_ms"]), stage
    for name, run in r.summary["damping"].items():  # it kept up: (almost) no tick missed
        assert run["filled"] <= 0.01 * run["rows"], (name, run["filled"], run["rows"])
    assert overall["rtt_dropped"] >= 0 and r.summary["designs"]["MPC"]["tolerates_s"] >= 0
    if overall.get("held_reads"):  # Linux time-stamps datagrams: the reads rest between ticks
        flown = r.summary["rows"] + sum(run["rows"] for run in r.summary["damping"].values())
        assert overall["held_reads"] >= 0.5 * flown, (overall["held_reads"], flown)
        # a hold ends just after the tick's position is due: it is read in the same wake-up
        assert overall["early_positions"] >= 0.5 * overall["held_reads"], overall["early_positions"]
