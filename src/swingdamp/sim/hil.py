"""The plant as real PX4 SITL's external simulator: the simulator_mavlink protocol, sans I/O.

PX4 built for SITL with the airframe ``none_iris`` (10016) connects to the simulator over TCP
(port 4560) and flies whatever physics answers it, in lockstep: every HIL_SENSOR the simulator
sends sets PX4's clock to its ``time_usec`` and lets PX4 run up to that time; PX4 answers with
HIL_ACTUATOR_CONTROLS (its mixer's motor outputs, 0..1) and the simulator integrates one step
(``STEP_US``) with them before sending the next HIL_SENSOR. HIL_GPS goes out at ``GPS_HZ``.

:class:`HilSimulator` holds the plant (``Plant(external_motors=True)``: no autopilot of ours)
and turns its truth into sensor messages with the scenario's noise: the accelerometer
(specific force with noise, vibration and bias, as HIGHRES_IMU gives it on our own endpoint),
the gyro, a magnetometer (the Earth's field at home, ``MAG_FIELD_GAUSS``), a barometer (the
standard atmosphere) and GPS. The payload's swing is sent to PX4 as the payload sensor would
send it, a DEBUG_VECT ``PAYLOAD`` on PX4's payload MAVLink port (``payload_message``); PX4
publishes it and streams it to the companion like any DEBUG_VECT, so the companion needs
nothing special. Deterministic: no clocks, no sockets (``src/swingdamp/sim/px4_sitl.py`` has those).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from swingdamp.sim.dynamics import quat_to_dcm
from swingdamp.sim.params import Scenario
from swingdamp.sim.plant import Plant
from swingdamp.sim.px4_protocol import geodetic

M = mavlink
STEP_US = 4000  # one lockstep step (jMAVSim's and Gazebo classic's 250 Hz)
GPS_HZ = 10.0
PAYLOAD_HZ = 50.0
# The Earth's field at PX4 SITL's default home (Zurich, WMM 2025): 0.217 N, 0.010 E, 0.427 D gauss
# (declination 2.6 deg, inclination 63 deg). EKF2 checks the field against its own WMM table.
MAG_FIELD_GAUSS = (0.2172, 0.0099, 0.4266)
MAG_NOISE_GAUSS = 0.003
BARO_NOISE_HPA = 0.01
# HIL_SENSOR fields_updated: accel (bits 0-2), gyro (3-5), mag (6-8), abs_pressure (9),
# pressure_alt (11), temperature (12); no differential pressure
FIELDS_IMU_MAG_BARO = 0x1BFF


def pressure_hpa(alt_m: float) -> float:
    """ISA static pressure at an altitude above mean sea level (hPa)."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


class HilSimulator:
    """The lockstep simulator's state machine: ``sensor_messages()`` for the current time,
    ``on_actuators(msg)`` with PX4's answer (steps the plant), ``payload_message()``."""

    def __init__(self, scenario: Scenario, mav: M.MAVLink | None = None, step_us: int = STEP_US):
        self.scenario = scenario
        self.plant = Plant(scenario, external_motors=True)
        self.plant.warm_up()
        self.step_us = step_us
        self.plant.advance_to(step_us * 1e-6)  # PX4 refuses a first IMU sample stamped 0
        self.mav = mav or M.MAVLink(None, srcSystem=1, srcComponent=M.MAV_COMP_ID_ALL)
        self._rng = np.random.default_rng(np.random.SeedSequence(scenario.seed).spawn(4)[3])
        self._next_gps_us = 0
        self.steps = 0
        self.armed = False
        self.motor_commands = (0.0, 0.0, 0.0, 0.0)

    @property
    def time_us(self) -> int:
        return self.plant.time_us

    def sensor_messages(self) -> list:
        """HIL_SENSOR at the plant's time, and HIL_GPS when one is due."""
        p, sc = self.plant, self.scenario
        t = self.time_us
        x = p.x
        R = np.empty((3, 3))
        quat_to_dcm(x[6:10], R)
        noise = sc.noise.enabled
        n = self._rng.standard_normal(8) if noise else np.zeros(8)
        mag = R.T @ np.asarray(MAG_FIELD_GAUSS) + MAG_NOISE_GAUSS * n[:3]
        alt = sc.home.alt_m - x[2]
        baro = pressure_hpa(alt) + BARO_NOISE_HPA * n[3]
        f, g = p.specific_force, p.gyro
        out = [M.MAVLink_hil_sensor_message(t, f[0], f[1], f[2], g[0], g[1], g[2], mag[0], mag[1], mag[2], baro,
                                            0.0, alt, 15.0 - 0.0065 * alt, FIELDS_IMU_MAG_BARO, 0)]
        if t >= self._next_gps_us:
            self._next_gps_us = t + int(1e6 / GPS_HZ)
            out.append(self.gps_message(n[4:7]))
        return out

    def gps_message(self, n) -> M.MAVLink_hil_gps_message:
        """HIL_GPS from the true position and velocity, with the scenario's position and
        velocity noise (lat/lon as our own endpoint gives them, :func:`swingdamp.sim.px4_protocol.geodetic`)."""
        sc, x = self.scenario, self.plant.x
        nz = sc.noise
        sp, sv = (nz.position_m, nz.velocity_mps) if nz.enabled else (0.0, 0.0)
        lat, lon, alt = geodetic(sc.home, (x[0] + sp * n[0], x[1] + sp * n[1], x[2] + sp * n[2]))
        vn, ve, vd = x[3] + sv * n[0], x[4] + sv * n[1], x[5] + sv * n[2]
        speed = math.hypot(vn, ve)
        cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) if speed > 0.1 else 65535
        return M.MAVLink_hil_gps_message(self.time_us, 3, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                         int(round(alt * 1000)), 30, 40, int(round(speed * 100)),
                                         int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), cog, 12)

    def on_actuators(self, msg) -> None:
        """PX4's HIL_ACTUATOR_CONTROLS: motor outputs 0..1 (PX4 quad-X order; linear thrust,
        THR_MDL_FAC = 0), zero unless armed; then one lockstep step of the plant."""
        self.armed = bool(msg.mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        tmax = self.scenario.vehicle.max_thrust_per_motor_n
        cmds = tuple(min(max(float(c), 0.0), 1.0) if self.armed else 0.0 for c in msg.controls[:4])
        self.motor_commands = cmds
        self.plant.set_motors([c * tmax for c in cmds])
        self.step()

    def step(self) -> None:
        """Advance the plant by one lockstep step with the motor commands in force."""
        self.plant.advance_to((self.time_us + self.step_us) * 1e-6)
        self.steps += 1

    def payload_message(self) -> M.MAVLink_debug_vect_message:
        """The payload sensor's DEBUG_VECT (theta_N, theta_E in rad, cable tension in N)."""
        tm = self.plant.telemetry()
        th = tm.payload_angles_rad
        return M.MAVLink_debug_vect_message(b"PAYLOAD", self.time_us, th[0], th[1], tm.cable_tension_n)


def px4_parameters(scenario: Scenario) -> dict[str, float]:
    """PX4 parameters that make its control allocation and thrust model those of the plant's
    vehicle (symmetric X, rotors at arm/sqrt(2) on each body axis, linear motors)."""
    v = scenario.vehicle
    a = v.arm_length_m / math.sqrt(2.0)
    km = v.yaw_moment_per_thrust_m
    rotors = [(a, a, km), (-a, -a, km), (a, -a, -km), (-a, a, -km)]  # PX4 quad-X: FR, RL, FL, RR
    out = {"CA_ROTOR_COUNT": 4.0, "THR_MDL_FAC": 0.0}
    for i, (px, py, k) in enumerate(rotors):
        out.update({f"CA_ROTOR{i}_PX": px, f"CA_ROTOR{i}_PY": py, f"CA_ROTOR{i}_KM": k})
    hover = (v.mass_kg + scenario.payload.total_mass_kg) * 9.80665 / (4 * v.max_thrust_per_motor_n)
    out["MPC_THR_HOVER"] = round(hover, 3)
    return out
