"""The plant in-process: dynamics + wind + sensors + autopilot, stepped in vehicle time.

Rates: physics ``scenario.physics_rate_hz`` (1 kHz default, RK4), rate loop and mixer 500 Hz,
estimator output and attitude loop 250 Hz, commander/navigator/position loop 50 Hz. Vehicle time
is an integer count of rate-loop ticks, so runs are bit-for-bit repeatable for a given seed.
The scenario's ``[[events]]`` (pilot, ground station, PX4 failsafes) are checked by the commander
in that 50 Hz tick, so they too fire at the same vehicle time in every run (not with
``external_motors``: real PX4 then has its own commander).

Typical use::

    plant = Plant(Scenario())
    plant.advance_to(3.0)
    plant.autopilot.arm()
    plant.autopilot.takeoff()
    plant.advance_to(15.0)
    sample = plant.telemetry()      # what the autopilot knows and streams (noisy)
    truth = plant.truth()           # ground truth, including payload angles and tension
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swingdamp.sim import dynamics as dyn
from swingdamp.sim.autopilot import Autopilot, Estimate, LandedState, NavState
from swingdamp.sim.cascade import quat_mul, quat_to_euler
from swingdamp.sim.params import PayloadKind, Scenario
from swingdamp.sim.sensors import NoiseSource
from swingdamp.sim.wind import Wind

AUTOPILOTS = ("px4", "ardupilot")  # the autopilots the plant can speak as
RATE_LOOP_HZ = 500
TICK_US = 1_000_000 // RATE_LOOP_HZ
ATTITUDE_DIV = 2  # 250 Hz
POSITION_DIV = 10  # 50 Hz


@dataclass(frozen=True)
class Telemetry:
    """What the autopilot estimates and reports. SI units, NED/FRD, radians."""

    time_us: int
    position_m: tuple
    velocity_mps: tuple
    acceleration_mps2: tuple
    attitude_q: tuple  # (w, x, y, z) body -> NED
    euler_rad: tuple  # roll, pitch, yaw
    body_rates_radps: tuple
    payload_angles_rad: tuple  # measured (theta_N, theta_E); NaN without a payload
    cable_tension_n: float  # measured; NaN without a payload
    thrust_sp: float  # normalised collective
    attitude_sp_q: tuple
    body_rates_sp_radps: tuple
    velocity_sp_mps: tuple  # position controller's velocity setpoint (NaN where not used)
    acceleration_sp_mps2: tuple  # position controller's output acceleration setpoint (afx..)
    mode: NavState
    armed: bool
    landed_state: LandedState
    hover_thrust: float
    specific_force_frd: tuple = (math.nan, math.nan, math.nan)  # the IMU's (m/s^2, body FRD): HIGHRES_IMU


@dataclass(frozen=True)
class Truth:
    time_us: int
    position_m: tuple
    velocity_mps: tuple
    acceleration_mps2: tuple
    attitude_q: tuple
    body_rates_radps: tuple
    rotor_thrust_n: tuple
    payload_angles_rad: tuple  # true projected angles of link 1 (NaN without payload)
    payload_angles2_rad: tuple  # link 2 (double pendulum), NaN otherwise
    payload_position_m: tuple  # last mass, NED (NaN without payload)
    cable_tension_n: float
    wind_mps: tuple
    on_ground: bool


class Plant:
    """Quadrotor + payload + PX4-like autopilot, advanced in vehicle time."""

    def __init__(self, scenario: Scenario | None = None, external_motors: bool = False, autopilot: str = "px4"):
        """``external_motors``: no autopilot of ours; the rotor thrust commands (N) are set with
        :meth:`set_motors` (real PX4 flying the plant as its external simulator, src/swingdamp/sim/hil.py).
        ``autopilot``: "px4" (the default) or "ardupilot" (:class:`swingdamp.sim.ardupilot.ArduCopter`: the
        same cascade behind ArduPilot Copter's modes and GUIDED rules; its link speaks ArduPilot's
        MAVLink, :func:`swingdamp.sim.protocols.protocol_for`)."""
        if autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot must be one of {', '.join(AUTOPILOTS)}, got {autopilot!r}")
        self.autopilot_kind = autopilot
        self.scenario = scenario = scenario or Scenario()
        self.external_motors = external_motors
        self._motor_ext = [0.0, 0.0, 0.0, 0.0]
        if scenario.physics_rate_hz % RATE_LOOP_HZ:
            raise ValueError(f"physics_rate_hz must be a multiple of {RATE_LOOP_HZ}")
        self.P = dyn.pack_params(scenario)
        self.x = dyn.initial_state(scenario)
        noise_seq, wind_seq, imu_seq = np.random.SeedSequence(scenario.seed).spawn(3)
        self._noise = NoiseSource(np.random.default_rng(noise_seq), scenario.noise.enabled)
        self._imu_noise = NoiseSource(np.random.default_rng(imu_seq), scenario.noise.enabled)  # its own stream
        self._specific_force = (math.nan, math.nan, math.nan)
        self._f_scratch = np.zeros(3)
        nz = scenario.noise
        self._imu_sd = math.hypot(nz.accel_mps2, nz.imu_vibration_mps2) if nz.enabled else 0.0
        self._wind = Wind(scenario.wind, np.random.default_rng(wind_seq))
        if autopilot == "ardupilot":
            from swingdamp.sim.ardupilot import ArduCopter as autopilot_class
        else:
            autopilot_class = Autopilot
        self.autopilot = autopilot_class(scenario.vehicle, dict(scenario.px4), events=scenario.events,
                                         has_rc=scenario.has_rc)  # the events fire in position_tick (50 Hz)
        self.autopilot.home = tuple(scenario.initial.position_m)
        self.f_ext = np.zeros(3)  # extra force on the vehicle (N, NED), for tests
        self._wind_v = self._wind.update(0.0, 0.0).copy()
        self._aux = np.zeros(dyn.N_AUX)
        self._motor = np.zeros(4)
        self._substeps = scenario.physics_rate_hz // RATE_LOOP_HZ
        self._dt_phys = 1.0 / scenario.physics_rate_hz
        self.tick = 0
        self._has_payload = scenario.payload.kind != PayloadKind.NONE
        self._mass_steps = sorted(scenario.payload.mass_steps, key=lambda m: m.t_s) if self._has_payload else []
        self.estimate = self._sample_estimate()
        self._gyro = self.estimate.rates

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the physics kernels without advancing the plant,
        so that the first real step is not seconds late."""
        scratch = self.x.copy()
        dyn.rk4_steps(scratch, self._motor.copy(), self._wind_v.copy(), self.f_ext.copy(), self.P,
                      self._dt_phys, 1, np.zeros(dyn.N_AUX))

    # ------------------------------------------------------------------ time
    @property
    def time_us(self) -> int:
        return self.tick * TICK_US

    @property
    def time_s(self) -> float:
        return self.tick * TICK_US * 1e-6

    def step(self) -> None:
        """One rate-loop tick (2 ms) with everything due in it."""
        k = self.tick
        ap = self.autopilot
        t = k * TICK_US * 1e-6
        if k % ATTITUDE_DIV == 0:
            self.estimate = self._sample_estimate()
        ext = self.external_motors
        if k % POSITION_DIV == 0:
            while self._mass_steps and t >= self._mass_steps[0].t_s:  # the scenario's pick-ups and drops
                self.change_payload_mass(self._mass_steps.pop(0).mass_kg)
            self._wind_v = self._wind.update(t, POSITION_DIV * TICK_US * 1e-6)
            if not ext:
                ap.position_tick(t, self.estimate, POSITION_DIV * TICK_US * 1e-6)
                ap.check_auto_disarm(t)
        if k % ATTITUDE_DIV == 0 and not ext:
            ap.attitude_tick(self.estimate)
        gn = self._noise.take(3)
        s = self.scenario.noise.gyro_radps
        x = self.x
        p, q, r = x[10:13].tolist()  # Python floats: the controllers' arithmetic on them is several times faster
        self._gyro = (p + s * gn[0], q + s * gn[1], r + s * gn[2])
        cmd = self._motor_ext if ext else ap.rate_tick(self._gyro, TICK_US * 1e-6)
        m = self._motor
        m[0], m[1], m[2], m[3] = cmd
        dyn.rk4_steps(x, m, self._wind_v, self.f_ext, self.P, self._dt_phys, self._substeps, self._aux)
        self.tick = k + 1

    def set_motors(self, thrusts_n) -> None:
        """The rotor thrust commands (N, PX4 quad-X order) in force until the next call
        (``external_motors`` only)."""
        self._motor_ext = [float(t) for t in thrusts_n]

    @property
    def gyro(self) -> tuple:
        """The gyro's latest sample (rad/s, body FRD, with the scenario's noise)."""
        return self._gyro

    @property
    def specific_force(self) -> tuple:
        """The accelerometer's latest sample (m/s^2, body FRD; noise, vibration, bias)."""
        return self._specific_force

    def advance_to(self, t_s: float) -> None:
        """Run until vehicle time reaches t_s (to the next 2 ms tick)."""
        end = math.ceil(round(t_s * 1e6) / TICK_US)
        while self.tick < end:
            self.step()

    def advance(self, dt_s: float) -> None:
        self.advance_to(self.time_s + dt_s)

    # ------------------------------------------------------------------ scenario changes
    def change_payload_mass(self, mass_kg: float) -> None:
        """Change the (first) payload mass mid-flight, e.g. a partial drop. Must stay > 0."""
        if not self._has_payload or not mass_kg > 0:
            raise ValueError("payload mass can only change to a positive value on a payload scenario")
        self.P[dyn.P_M1] = mass_kg

    # ------------------------------------------------------------------ sensing
    def _sample_estimate(self) -> Estimate:
        x = self.x[:13].tolist()  # Python floats (see step)
        nz = self.scenario.noise
        n = self._noise.take(14)
        pos = (x[0] + nz.position_m * n[0], x[1] + nz.position_m * n[1], x[2] + nz.position_m * n[2])
        vel = (x[3] + nz.velocity_mps * n[3], x[4] + nz.velocity_mps * n[4], x[5] + nz.velocity_mps * n[5])
        a = self._aux[:3].tolist()
        acc = (a[0] + nz.accel_mps2 * n[6], a[1] + nz.accel_mps2 * n[7], a[2] + nz.accel_mps2 * n[8])
        h = 0.5 * nz.attitude_rad
        dq = (1.0, h * n[9], h * n[10], h * n[11])
        nq = math.sqrt(1.0 + dq[1] ** 2 + dq[2] ** 2 + dq[3] ** 2)
        q = quat_mul((x[6], x[7], x[8], x[9]), (1.0 / nq, dq[1] / nq, dq[2] / nq, dq[3] / nq))
        self._specific_force = self._sample_imu()
        if self._has_payload:
            tn, te = dyn.projected_angles(self.x[17:20])
            b = nz.payload_angle_bias_rad
            self._payload_meas = (tn + b[0] + nz.payload_angle_rad * n[12],
                                  te + b[1] + nz.payload_angle_rad * n[13])
        else:
            self._payload_meas = (math.nan, math.nan)
        return Estimate(pos=pos, vel=vel, acc=acc, q=q, rates=(x[10], x[11], x[12]))

    def _sample_imu(self) -> tuple:
        """The accelerometer: true specific force in body FRD, R^T (a - g), with white noise,
        vibration and a constant bias (scenario [noise]); rotations from the true attitude."""
        nz = self.scenario.noise
        n = self._imu_noise.take(3)
        f = self._f_scratch
        dyn.specific_force_body(self.x[6:10], self._aux[0:3], f)
        f0, f1, f2 = f.tolist()
        sd = self._imu_sd
        b = nz.accel_bias_mps2
        return (f0 + b[0] + sd * n[0], f1 + b[1] + sd * n[1], f2 + b[2] + sd * n[2])

    def telemetry(self) -> Telemetry:
        """The latest estimate and autopilot outputs, as PX4 would stream them."""
        est = self.estimate
        ap = self.autopilot
        pc = ap.pos_ctl
        tension = self._aux[dyn.AUX_T1] if self._has_payload else math.nan
        return Telemetry(
            time_us=self.time_us, position_m=est.pos, velocity_mps=est.vel, acceleration_mps2=est.acc,
            attitude_q=est.q, euler_rad=quat_to_euler(est.q), body_rates_radps=self._gyro,
            payload_angles_rad=self._payload_meas, cable_tension_n=float(tension),
            thrust_sp=ap.thrust_sp, attitude_sp_q=ap.q_sp, body_rates_sp_radps=tuple(ap.rates_sp),
            velocity_sp_mps=pc.vel_sp, acceleration_sp_mps2=pc.acc_sp, mode=ap.nav_state,
            armed=ap.armed, landed_state=ap.landed_state, hover_thrust=ap.hover_thrust,
            specific_force_frd=self._specific_force)

    def truth(self) -> Truth:
        x = self.x
        kind = self.scenario.payload.kind
        nan2 = (math.nan, math.nan)
        if kind == PayloadKind.NONE:
            ang, ang2, ppos = nan2, nan2, (math.nan,) * 3
        else:
            ang = dyn.projected_angles(x[17:20])
            last = x[0:3] + self.P[dyn.P_L1] * x[17:20]
            ang2 = nan2
            if kind == PayloadKind.DOUBLE:
                ang2 = dyn.projected_angles(x[23:26])
                last = last + self.P[dyn.P_L2] * x[23:26]
            ppos = tuple(float(v) for v in last)
        return Truth(
            time_us=self.time_us, position_m=tuple(x[0:3]), velocity_mps=tuple(x[3:6]),
            acceleration_mps2=tuple(self._aux[0:3]), attitude_q=tuple(x[6:10]),
            body_rates_radps=tuple(x[10:13]), rotor_thrust_n=tuple(x[13:17]),
            payload_angles_rad=ang, payload_angles2_rad=ang2, payload_position_m=ppos,
            cable_tension_n=float(self._aux[dyn.AUX_T1]) if kind != PayloadKind.NONE else math.nan,
            wind_mps=tuple(self._wind_v), on_ground=bool(self._aux[dyn.AUX_GROUNDED] > 0.5))
