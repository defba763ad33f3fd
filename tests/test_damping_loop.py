"""The damping flight's decisions sans I/O (src/swingdamp/flights/damping_loop.py): samples in,
setpoints, log rows and stops out, with no vehicle, socket or event loop. The same loop flies
every lockstep and UDP damping flight (tests/test_damping_flight.py, test_controller_failure.py,
test_takeover_flights.py), whose logs are byte for byte what they were before it was split off."""

import asyncio
import math

import pytest

from swingdamp.control.base import Measurement, SetpointKind
from swingdamp.plan.flight_plan import Step, plan_from_mapping
from swingdamp.link.px4 import MASK_ACC_NE_POS_D as ACCELERATION_MASK, MASK_VEL_NE_POS_D as VELOCITY_MASK
from swingdamp.plan.schedule import StepSchedule
from swingdamp.link.session import Sample
from swingdamp.flights.common import ControllerFailure, SafetyMonitor, UserAbort
from swingdamp.flights.damping_loop import DampingLoop, Stop, Tick

TS = 0.03
PLAN = plan_from_mapping({"name": "loop"})


class Pull:
    """A controller that pulls towards the reference (acceleration, or velocity for ``kind``),
    counting what it was given."""

    name = "MPC"

    def __init__(self, kind=SetpointKind.ACCELERATION):
        self.kind, self.steps, self.observed, self.held = kind, [], [], []
        self.last_compute_s = self.last_compute_cpu_s = 0.0

    def reset(self):
        self.steps.clear()

    def step(self, m: Measurement, reference):
        self.steps.append((m.t_s, reference))
        return (0.5 * (reference[0] - m.v_n), 0.5 * (reference[1] - m.v_e))

    def observe(self, m, reference):
        self.observed.append(m.t_s)

    def hold_integrators(self, hold):
        self.held.append(hold)

    def state(self):
        return {"n_steps": len(self.steps)}


def sample(t, v_n=0.0, theta_n=0.0, filled=False, angles_at=None):
    return Sample(t_s=t, t_meas_s=t - 0.01, position_ned=(0.0, 0.0, -2.5), velocity_ned=(v_n, 0.0, 0.0),
                  attitude_rpy=(0.0, 0.0, 0.0), thrust=0.5, acc_sp_ned=(0.1, 0.0, 0.0),
                  payload_angles=(theta_n, 0.0), mode="OFFBOARD", armed=True, landed_state=2,
                  payload_t_s=t if angles_at is None else angles_at, filled=filled)


def loop_of(ctl, lead_s=0.3, steps=((1.0, 0.6),), abort=None, pause=None):
    schedule = StepSchedule([Step(v, 0.0, d) for v, d in steps], lead_s=lead_s)
    return DampingLoop(ctl, schedule, (1.0, 0.0), -2.5, 0.0, SafetyMonitor(PLAN.safety, (0.0, 0.0)), PLAN.safety,
                       abort or asyncio.Event(), pause)


def fly(loop, n, start=10.0, **kw):
    return [loop.on_sample(sample(start + i * TS, **kw)) for i in range(n)]


def test_an_acceleration_controller_flies_from_the_hover_through_its_steps_to_the_end():
    ctl = Pull()
    loop = loop_of(ctl)
    ticks = []
    while not ticks or not ticks[-1].done:  # the driver stops at the end, as here
        ticks.append(loop.on_sample(sample(10.0 + len(ticks) * TS)))
        assert isinstance(ticks[-1], Tick) and len(ticks) < 100
    assert all(o.setpoint.type_mask == ACCELERATION_MASK for o in ticks)  # it holds the hover itself
    assert [o.row["step"] for o in ticks[:10]] == [0] * 10 and ticks[-1].row["step"] == 0  # lead, steps, end
    assert {o.ref for o in ticks if o.row["step"] == 1} == {(1.0, 0.0)}
    assert ticks[12].setpoint.acc[0] == pytest.approx(0.5) and ticks[12].setpoint.pos[2] == -2.5
    assert ctl.held[:10] == [True] * 10 and ctl.held[12] is False  # integrators held until the first step
    assert loop.flown.completed and len(loop.flown.rows["t"]) == len(ticks) == len(ctl.steps)
    assert loop.flown.rows["t"][0] == pytest.approx(-0.3)  # from the first step
    assert ticks[5].row["n_steps"] == 6 and ticks[5].row["stage"] == "damping-MPC"


def test_a_velocity_controller_leaves_the_settling_to_the_autopilots_hold():
    ctl = Pull(SetpointKind.VELOCITY)
    out = fly(loop_of(ctl), 20)
    settling = [o for o in out if o.row["step"] == 0][:10]
    assert all(o.setpoint.type_mask == VELOCITY_MASK and o.setpoint.vel[:2] == (0.0, 0.0) for o in settling)
    assert all(o.measurement is None for o in settling) and ctl.steps  # stepped only from the first step
    stepping = [o for o in out if o.row["step"] == 1]
    assert stepping[0].setpoint.vel[0] == pytest.approx(0.5) and stepping[0].measurement is not None


def test_a_missed_tick_is_logged_and_observed_but_nothing_is_sent():
    ctl = Pull()
    loop = loop_of(ctl)
    fly(loop, 3)
    out = loop.on_sample(sample(10.09, filled=True))
    assert isinstance(out, Tick) and out.setpoint is None and out.row["filled"] == 1
    assert ctl.observed == [10.09] and len(ctl.steps) == 3 and loop.flown.filled == 1
    assert out.row["sp_a_n"] == loop.sp.acc[0]  # the setpoint in force, as logged


def test_stale_angles_stop_the_flight_on_the_velocity_hold():
    loop = loop_of(Pull())
    fly(loop, 3)
    out = loop.on_sample(sample(10.09, angles_at=9.8))
    assert isinstance(out, Stop) and isinstance(out.why, ControllerFailure) and not out.calm
    assert "no payload angles for 0.29 s" in out.message and "velocity hold has the vehicle" in out.message
    assert out.setpoint.type_mask == VELOCITY_MASK and out.setpoint.vel[:2] == (0.0, 0.0)


def test_a_non_finite_setpoint_never_leaves_the_loop():
    ctl = Pull()
    ctl.step = lambda m, ref: (math.nan, 0.0)
    out = loop_of(ctl).on_sample(sample(10.0))
    assert isinstance(out, Stop) and "gave a non-finite setpoint (nan, 0.0)" in str(out.why)
    assert out.setpoint.type_mask == VELOCITY_MASK


def test_a_swing_above_the_hand_back_angle_hands_back_and_asks_for_calm():
    loop = loop_of(Pull())
    fly(loop, 3)
    out = loop.on_sample(sample(10.09, theta_n=math.radians(PLAN.safety.handback_swing_deg + 1.0)))
    assert isinstance(out, Stop) and out.why is None and out.calm and out.setpoint.type_mask == VELOCITY_MASK
    assert loop.flown.handed_back == out.message and "handed back to the autopilot's velocity hold" in out.message


def test_the_pilots_abort_stops_at_once_and_sends_nothing():
    abort = asyncio.Event()
    loop = loop_of(Pull(), abort=abort)
    fly(loop, 2)
    abort.set()
    out = loop.on_sample(sample(10.06))
    assert isinstance(out, Stop) and isinstance(out.why, UserAbort) and out.setpoint is None


def test_a_paused_schedule_stands_still_and_its_ticks_belong_to_no_step():
    pause = asyncio.Event()
    ctl = Pull()
    loop = loop_of(ctl, lead_s=0.0, steps=((1.0, 0.3),), pause=pause)
    fly(loop, 3)
    pause.set()
    paused = fly(loop, 20, start=10.09)
    assert {o.ref for o in paused} == {(0.0, 0.0)} and {o.row["stage"] for o in paused} == {"damping-MPC-paused"}
    assert not any(o.done for o in paused) and len(loop.flown.rows["t"]) == 3 and loop.flown.paused_steps == {1}
    pause.clear()
    resumed = fly(loop, 12, start=10.69)
    assert resumed[0].ref == (1.0, 0.0) and any(o.done for o in resumed)  # where it stopped, then the end
