"""Real time on a companion computer: stalls of our own loop never pass for the link's latency,
never a design that is unstable on its own model, heavy work off the loop, the loop's figures."""

import asyncio
import math
import pickle

import numpy as np
import pytest

from swingdamp.design.factory import build_controller, design_damping
from swingdamp.fit.model import ModelKind
from swingdamp.fit.pipeline import fit_logs
from swingdamp.loop_monitor import LoopMonitor, StageFigures, format_loop_line
from swingdamp.offload import Offloader
from swingdamp.plan.flight_plan import plan_from_mapping
from swingdamp.sim.lockstep import LockstepVehicle
from swingdamp.sim.faults import LinkFaults
from swingdamp.sim.params import Scenario
from swingdamp.sim.plant import Plant
from tests.id_flights import id_flight
from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S

PLAN = plan_from_mapping({"name": "rt", "damping": {"controllers": ["PID", "LQR", "MPC"], "settle_s": 2.0,
                                                    "steps": [[1.0, 5.0], [0.0, 5.0]]}})


@pytest.fixture(scope="module")
def models():
    log = id_flight(0.2, 1.0)
    return {ModelKind.DELAY: fit_logs([log], "dmdc")[0], ModelKind.PHYSICAL: fit_logs([log], "greybox")[0]}


def test_a_design_unstable_on_its_own_model_is_never_flown(models):
    # a round trip of 500 ms asks for 570 ms of loop delay: neither design settles there on its
    # own model (what `make demo` flew on a loaded machine); the designs for a local link do
    d = design_damping(PLAN, models, 0.5)
    assert [c.name for c in d.controllers] == ["PID", "LQR", "MPC"] and not d.refused
    for name in ("LQR", "MPC"):
        dsg = d.designs[name]
        assert dsg.tolerates_s >= 0 and dsg.designed_for_s == pytest.approx(0.03), dsg
        assert dsg.fallback_from_s == pytest.approx(0.57) and d.summary()[name]["fallback_from_s"] == dsg.fallback_from_s
        assert any(line.startswith(f"{name}: the design for 570 ms") for line in d.said)
    # a design that settles at its delay is flown as designed
    d = design_damping(PLAN, models, 0.05)
    assert d.designs["MPC"].designed_for_s == pytest.approx(0.12) and not d.said


def test_controllers_designed_in_a_worker_process_fly_as_if_designed_here(models):
    mine = build_controller("MPC", models, PLAN)
    with Offloader(process=True) as off:
        theirs = asyncio.run(off.run(build_controller, "MPC", models, PLAN))
    for ctl in (mine, theirs):
        ctl.reset()
    from swingdamp.control.base import Measurement

    # the same design to the last bits: a worker's BLAS may round a product differently (memory
    # alignment picks its kernels), so equal within 1e-12, not bit for bit; lockstep runs design in
    # process, where runs of a seed stay byte-identical
    for k in range(200):
        m = Measurement(k * 0.03, 0.5 * math.sin(k / 20), 0.0, 0.05 * math.cos(k / 15), 0.0)
        assert np.allclose(mine.step(m, (1.0, 0.0)), theirs.step(m, (1.0, 0.0)), rtol=1e-12, atol=1e-15)
    assert pickle.loads(pickle.dumps(mine)).name == "MPC"


def connected_lockstep(latency_s: float) -> LockstepVehicle:
    faults = LinkFaults(latency_s=latency_s, keep_order=True) if latency_s else None
    plant = Plant(Scenario(seed=5))
    plant.warm_up()
    v = LockstepVehicle(plant, faults=faults, sample_time_s=DEFAULT_SAMPLE_TIME_S)
    asyncio.run(v.connect())
    return v


def test_round_trips_across_a_stall_of_ours_are_dropped_not_designed_for():
    v = connected_lockstep(0.025)
    s = v.session
    asyncio.run(v._sleep(2.0))
    rest = s.rtt_s
    assert rest == pytest.approx(0.05, abs=0.005)
    for _ in range(3):  # our loop stops for 0.4 s three times, a TIMESYNC request in flight each time
        asyncio.run(v._wait_until(lambda: s._timesync_sent, 1.0, "a TIMESYNC request"))
        v.stall(0.4)
        asyncio.run(v._sleep(1.0))
    assert s.rtt_dropped >= 3 and s.lost is None
    assert max(s.rtt_samples) < 0.06 and s.rtt_s == pytest.approx(rest, abs=0.005)


def test_a_stall_of_ours_longer_than_the_watchdog_is_not_a_lost_link():
    v = connected_lockstep(0.0)
    v.stall(0.8)  # the telemetry waited for us: it is all there once we read again
    asyncio.run(v._sleep(1.0))
    assert v.session.lost is None


def test_stage_figures_on_plain_values():
    f = StageFigures("damping", lags_s=[0.001, 0.004, 0.030], lateness_s=list(np.linspace(0, 0.002, 1001)),
                     cpu_s=0.3, ticks=1000)
    d = f.as_dict(0.03)
    assert d["stall_max_ms"] == pytest.approx(30.0) and d["cpu_us_per_tick"] == pytest.approx(300.0)
    assert d["cpu_pct_1x"] == pytest.approx(1.0) and d["lateness_p999_ms"] == pytest.approx(1.998, abs=1e-3)
    line = format_loop_line({"overall": d, "damping": d})
    assert line.startswith("loop stall max ms: 30.0") and "300 us/tick (1.0 % of a core at 1x)" in line


def _monitored(block, check=lambda mon, after=False: None) -> dict:
    """The monitor's summary of a stage "busy" whose loop runs ``block()`` between two sleeps
    (``check(mon)`` right after it, and again after the second sleep with ``after=True``)."""
    async def fly():
        mon = LoopMonitor(0.03)
        async with mon:
            mon.stage("busy")
            await asyncio.sleep(0.05)
            block()
            check(mon)
            await asyncio.sleep(0.05)
            check(mon, after=True)
        return mon.summary()
    return asyncio.run(fly())


def test_the_monitor_sees_a_blocked_loop():
    import time

    def stalled(mon, after=False):
        assert mon.stalled() is not after

    out = _monitored(lambda: time.sleep(0.12), stalled)  # the loop blocked
    assert out["busy"]["stall_max_ms"] >= 100 and out["overall"]["stalls"] == 1
    assert out["overall"]["worst_stalls"][0]["cpu_ms"] < 50  # it slept: the loop was blocked, not computing


def test_a_stall_says_how_much_of_it_the_loop_computed():
    import time

    def compute():  # 80 ms of this thread's CPU on the loop
        t = time.thread_time()
        while time.thread_time() - t < 0.08:
            pass

    worst = _monitored(compute)["overall"]["worst_stalls"][0]
    assert worst["ms"] >= 80 and worst["cpu_ms"] >= 80 and worst["stage"] == "busy"


def test_after_a_hand_back_the_next_controller_starts_from_a_calm_payload(models, tmp_path):
    """A hand-back (swing above safety.handback_swing_deg) leaves the vehicle to the autopilot's
    hold until the swing has stayed under half the limit for a whole period: a swinging payload
    passes through zero twice a period, and the next controller must not start on a zero crossing."""
    from swingdamp.logs import read_log
    from swingdamp.mission import run_mission
    from swingdamp.sim.lockstep import lockstep_vehicle

    plan = plan_from_mapping({"name": "handback", "safety": {"handback_swing_deg": 3.0},
                              "damping": {"controllers": ["LQR", "MPC"], "settle_s": 2.0,
                                          "steps": [[1.5, 8.0], [0.0, 8.0]]}})
    result = asyncio.run(run_mission(lockstep_vehicle(plan, Scenario(seed=2)), plan, tmp_path, models=models,
                                     report=False))
    lqr, mpc = result.damping
    assert lqr.handed_back, result.status_text
    first = read_log(mpc.log)
    t0 = first["t"][0]
    start = np.abs(np.degrees(first["theta_n"][first["t"] < t0 + 1.0]))
    assert start.max() < 1.5 + 0.3, start.max()  # calm when it took over (a little motion within a second)


def test_the_demo_picks_the_speed_this_machine_sustains():
    from swingdamp.sim.demo_speed import pick_speed

    assert pick_speed(0.03, 0.0001).speed == 10.0  # an idle desktop-class machine
    assert pick_speed(0.2, 0.0001).speed == 3.0  # a companion computer: the CPU decides
    slow = pick_speed(0.03, 0.0038)  # the cores taken by other work: the scheduler's lateness decides
    assert slow.speed == 2.0 and "8 ms of lateness" in slow.reason
    assert pick_speed(0.03, 0.02).speed == 1.0  # late at 1x is late, not lost
    for cost, late in ((0.7, 0.0), (0.03, 0.03)):  # cannot keep up even at 1x: said, not flown
        c = pick_speed(cost, late)
        assert not c.feasible and "cannot fly the demo in real time" in c.reason


def test_the_worker_process_does_not_outlive_a_killed_companion(tmp_path):
    """A companion killed outright (SIGKILL, the OOM killer) leaves no worker behind: the kernel
    kills it with its parent (PR_SET_PDEATHSIG; its own watch of its parent runs SCHED_IDLE and
    may wait seconds for a core on a busy machine). The companion is killed as soon as its worker
    exists, before the worker's start-up and imports (SCHED_IDLE: minutes on a loaded machine)
    are done: a worker that starts after its companion died must end too."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from swingdamp.sim.process import ROOT

    code = ("from swingdamp.offload import Offloader\nimport time\no = Offloader(process=True).start()\n"
            "print(next(iter(o._pool._processes)), flush=True)\ntime.sleep(60)\n")  # spawned, not yet up
    child = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    worker = int(child.stdout.readline())
    os.kill(worker, 0)  # it is there
    child.send_signal(signal.SIGKILL)
    child.wait()
    def exited() -> bool:  # gone, or a zombie (it has exited; whoever inherited it reaps it when it can)
        try:
            return open(f"/proc/{worker}/stat").read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
        except FileNotFoundError:
            return True
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        if exited():
            break
        time.sleep(0.05)
    else:
        os.kill(worker, signal.SIGKILL)
        raise AssertionError(f"the worker {worker} outlived its companion")
