"""benchmarks/sim_to_real.py's measurements (issue 29, item 2): the payload's pull on the vehicle
read off a flight, the tilt's frequency response, and the replay of the real l = 1 m flight with
the ULog's gains on the Honeybee as flown (swingdamp.sim.params.HONEYBEE_AS_FLOWN)."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import lfilter

from benchmarks.sim_to_real import (figures, flight_payload_pull, payload_flights, payload_pull, replay,
                                    single_pendulum, tilt_frequency_response, LEAD_IN_S)
from swingdamp.sim.autopilot import PositionTarget
from swingdamp.sim.params import HONEYBEE_AS_FLOWN, HONEYBEE_ULOG_PX4, PayloadParams, Scenario, VehicleParams
from swingdamp.sim.plant import Plant
from swingdamp.sim.scripted import enter_offboard, take_off
from tests.real_data import needs_real_data

NAN = math.nan


def _step_flight(vehicle: VehicleParams, payload: PayloadParams, ts: float = 0.03, seconds: float = 48.0):
    """The plant flying +-1 m/s North steps every 8 s (the shared flights' pattern), sampled every ts."""
    plant = Plant(Scenario(vehicle=vehicle, payload=payload, px4=HONEYBEE_ULOG_PX4))
    ap = plant.autopilot
    z = take_off(plant, 5.0, hover_s=2.0)
    enter_offboard(plant, PositionTarget(pos=(NAN, NAN, z), vel=(0.0, 0.0, NAN)))
    v, a_sp, theta = [], [], []
    for k in range(int(seconds / ts)):
        sp = 1.0 if (k * ts) % 16.0 < 8.0 else -1.0
        ap.set_position_target(PositionTarget(pos=(NAN, NAN, z), vel=(sp, 0.0, NAN)))
        plant.advance(ts)
        tm = plant.telemetry()
        v.append(tm.velocity_mps[0])
        a_sp.append(tm.acceleration_sp_mps2[0])
        theta.append(tm.payload_angles_rad[0])
    theta = np.asarray(theta)
    return np.asarray(v), np.asarray(a_sp), theta - theta.mean()


@pytest.mark.parametrize("mass_kg", [0.796, 1.11])
def test_the_payload_pull_is_the_mass_ratio_on_the_plant(mass_kg):
    payload = PayloadParams(mass_kg=0.2, cable_length_m=1.0)
    vehicle = dataclasses.replace(VehicleParams(), mass_kg=mass_kg)
    pull = payload_pull(*_step_flight(vehicle, payload), 0.03, nominal=0.2 / mass_kg)
    assert pull.ratio == pytest.approx(0.2 / mass_kg, rel=0.08)
    assert pull.vehicle_mass_kg(0.2) == pytest.approx(mass_kg, rel=0.08)


def test_the_tilt_frequency_response_of_a_known_lag():
    # a setpoint of random steps through a 40 ms delay and an 80 ms first-order lag, at 200 Hz
    dt, delay, tau = 0.005, 8, 0.08
    rng = np.random.default_rng(1)
    sp = np.repeat(rng.normal(0.0, 0.1, (2, 400)), 50, axis=1)
    a = math.exp(-dt / tau)
    tilt = lfilter([1 - a], [1, -a], np.concatenate([np.zeros((2, delay)), sp[:, :-delay]], axis=1), axis=1)
    freqs = (0.5, 1.0, 2.0, 4.0)
    h = tilt_frequency_response(sp, tilt, dt, freqs)
    for f, hf in zip(freqs, h):
        z = np.exp(2j * math.pi * f * dt)
        expect = (1 - a) / (1 - a / z) * z ** -delay  # the discrete filter's own response
        assert abs(hf - expect) < 0.02, f


@needs_real_data
def test_the_real_payloads_pull_their_vehicle_less_than_the_default_honeybee_predicts():
    singles = [p for p in payload_flights() if single_pendulum(p)]
    masses = []
    for path in singles:
        pull = flight_payload_pull(path)
        assert 0.6 < pull.ratio / pull.nominal < 0.8, path.name  # 0.75x and 0.69x
        masses.append(pull.vehicle_mass_kg(pull.nominal * VehicleParams().mass_kg))
    assert min(masses) <= HONEYBEE_AS_FLOWN.mass_kg <= max(masses)  # 1.07 and 1.15 kg: the profile's 1.11


@needs_real_data
@pytest.mark.parametrize("length", ["1", "2"])
def test_the_replays_with_the_ulogs_gains_on_the_honeybee_as_flown_meet_the_targets(length):
    # measured: l = 1 m corr 0.93 (0.81 on the default vehicle), peak -8 %, f +1.6 %, v NMAE 0.016;
    # l = 2 m 0.97 (0.91), +4 %, +1.6 %, 0.015
    path = next(p for p in payload_flights() if f"_l-{length}_" in p.name)
    f = figures(replay(path, HONEYBEE_ULOG_PX4, LEAD_IN_S, HONEYBEE_AS_FLOWN))
    assert f["theta_corr"] >= 0.9
    assert abs(f["peak_error"]) <= 0.10
    assert abs(f["f_error"]) <= 0.03
    assert f["v_nmae"] <= 0.03
