"""A damping controller that fails (a non-finite output, a missing measurement) never reaches
the autopilot: the velocity hold takes over, the run ends failed with the reason, and the
vehicle lands. Flown in lockstep against the plant's PX4 protocol."""

import asyncio
import math

import pytest

from swingdamp.control.base import Measurement, SetpointKind
from swingdamp.sim.lockstep import lockstep_vehicle
from swingdamp.plan.flight_plan import not_flyable, plan_from_mapping
from swingdamp.flights.common import ControllerFailure
from swingdamp.flights.damping import fly_damping
from swingdamp.sim.params import Scenario
from swingdamp.sim.px4_protocol import M

PLAN = plan_from_mapping({"name": "failing", "damping": {"controllers": ["MPC"], "settle_s": 1.0,
                                                          "steps": [[1.0, 6.0], [0.0, 6.0]]}})


class Scripted:
    """An acceleration controller that flies a gentle pull, then does what ``fault`` says."""

    name = "MPC"
    kind = SetpointKind.ACCELERATION

    def __init__(self, fault, after=40):
        self.fault, self.after, self.n, self.last_compute_s, self.last_compute_cpu_s = fault, after, 0, 0.0, 0.0

    def reset(self):
        self.n = 0

    def step(self, m: Measurement, reference):
        self.n += 1
        if self.n > self.after:
            return self.fault(self)
        return (0.3 * (reference[0] - m.v_n), 0.0)

    def state(self):
        return {}


def fly(tmp_path, make_controller):
    vehicle = lockstep_vehicle(PLAN, Scenario())
    ctl = make_controller(vehicle)
    sent = []
    receive = vehicle.protocol.receive_datagram

    def spy(data):  # every setpoint that reaches the plant
        for msg in M.MAVLink(None, 9, 9).parse_buffer(data) or []:
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                sent.append(msg)
        return receive(data)
    vehicle.protocol.receive_datagram = spy

    async def run():
        async with vehicle:
            await vehicle.connect()
            runs = []
            with pytest.raises(ControllerFailure) as exc:
                await fly_damping(vehicle, PLAN, [ctl], tmp_path, {}, runs)
            return exc.value, runs
    failure, runs = asyncio.run(run())
    return failure, runs, sent, vehicle


def test_a_non_finite_output_hands_over_to_the_velocity_hold_and_lands(tmp_path):
    failure, runs, sent, vehicle = fly(tmp_path, lambda v: Scripted(lambda c: (math.nan, 0.0)))
    assert "MPC gave a non-finite setpoint (nan, 0.0)" in str(failure)
    assert all(math.isfinite(v) for m in sent for v in (m.afx, m.afy, m.vx, m.vy, m.z))
    acc = [m for m in sent if m.type_mask == 2363]
    assert len(acc) >= 40  # it flew, then
    after = sent[sent.index(acc[-1]) + 1:]
    assert after and after[0].type_mask == 2531 and after[0].vx == 0.0  # the velocity hold, at once
    assert not vehicle.state.armed and runs[0].rows >= 40  # landed, and the log was kept (its hover and pull)


def test_a_stale_payload_angle_is_a_controller_failure(tmp_path):
    def sensor_stops(vehicle):
        def fault(ctl):
            vehicle.protocol._streams[M.MAVLINK_MSG_ID_DEBUG_VECT].interval_us = 0  # DEBUG_VECT ends
            return (0.0, 0.0)
        return Scripted(fault)
    failure, runs, sent, vehicle = fly(tmp_path, sensor_stops)
    assert "MPC: no payload angles for 0.2" in str(failure) and "max_measurement_age_s" in str(failure)
    assert not vehicle.state.armed


def test_lqr_and_mpc_without_a_payload_sensor_are_refused_before_takeoff():
    plan = plan_from_mapping({"flight": {"payload_angles": "none"},
                              "damping": {"controllers": ["PID", "LQR", "MPC"], "steps": [[1.0, 5.0], [0.0, 5.0]]}})
    assert "LQR and MPC damping needs the payload's swing angles" in not_flyable(plan)
    assert not_flyable(plan_from_mapping({"flight": {"payload_angles": "none"},
                                          "damping": {"controllers": ["PID"], "steps": [[1.0, 5.0]]}})) is None
