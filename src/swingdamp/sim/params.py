"""Plain-data parameters of the plant: vehicle, payload, wind, sensor noise, initial state.

Every field carries its unit in its name or comment. Frames: NED for the world, FRD for the
body. Defaults are the thesis multirotor "Honeybee" (DESIGN.md section 5).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from swingdamp._tomlschema import spec

GRAVITY_MPS2 = 9.80665  # standard gravity (PX4's CONSTANTS_ONE_G)


class PayloadKind(enum.IntEnum):
    """Which payload hangs under the vehicle."""

    NONE = 0
    SINGLE = 1  # point mass on one rigid cable
    DOUBLE = 2  # two point masses on two rigid links (an elongated payload)


@dataclass(frozen=True)
class VehicleParams:
    """Quadrotor airframe (X configuration, PX4 motor numbering)."""

    mass_kg: float = spec(0.796, gt=0.0)
    inertia_kgm2: tuple[float, float, float] = spec((9.305e-4, 1.326e-3, 1.95e-3), gt=0.0)  # diag, FRD
    arm_length_m: float = spec(0.11, gt=0.0)  # centre to each motor
    motor_time_constant_s: float = spec(0.015, gt=0.0)  # first-order thrust lag
    max_thrust_per_motor_n: float = spec(6.85, gt=0.0)
    yaw_moment_per_thrust_m: float = spec(0.016, gt=0.0)  # reaction torque (N m) per N of rotor thrust
    drag_area_m2: tuple[float, float, float] = spec((0.8 * 0.12, 0.8 * 0.12, 0.8 * 0.32), ge=0.0)  # C_D*A, FRD
    air_density_kgpm3: float = spec(1.225, gt=0.0)


@dataclass(frozen=True)
class MassStep:
    """At vehicle time t_s the (first) payload mass becomes mass_kg: a pick-up or a partial drop."""

    t_s: float = spec(ge=0.0)
    mass_kg: float = spec(gt=0.0)


@dataclass(frozen=True)
class PayloadParams:
    """Suspended payload. For DOUBLE, link 1 (mass_kg, cable_length_m) hangs from the vehicle
    and link 2 (mass2_kg, length2_m) hangs from the first mass."""

    kind: PayloadKind = PayloadKind.SINGLE
    mass_kg: float = spec(0.2, gt=0.0)
    cable_length_m: float = spec(1.0, gt=0.0)
    # Fitted on the shared real flights (benchmarks/sim_to_real.py --calibrate): the pair that makes
    # the replayed swing's damping ratio the real one (0.0095 on l = 2 m, 0.0080 on l = 1 m, measured
    # alike on both by swingdamp.fit.swing_mode); with 0.01 / 0.001 the plant damped 40-60 % more.
    # The cable's own damping is not separable from drag at this level (0.001 moves zeta < 10 %).
    cable_damping_nms: float = spec(0.0, ge=0.0)  # torque per cable angular rate, N m s/rad
    drag_area_m2: float = spec(0.005, ge=0.0)  # C_D*A of each payload mass
    mass2_kg: float = spec(0.1, gt=0.0)
    length2_m: float = spec(0.6, gt=0.0)
    damping2_nms: float = spec(0.001, ge=0.0)
    mass_steps: tuple[MassStep, ...] = ()  # [[payload.mass_steps]]: the mass changes mid-flight

    @property
    def total_mass_kg(self) -> float:
        if self.kind == PayloadKind.NONE:
            return 0.0
        if self.kind == PayloadKind.SINGLE:
            return self.mass_kg
        return self.mass_kg + self.mass2_kg


@dataclass(frozen=True)
class WindStep:
    """At vehicle time t_s the mean wind becomes velocity_mps (NED, air velocity over ground)."""

    t_s: float = spec(ge=0.0)
    velocity_mps: tuple[float, float, float]


@dataclass(frozen=True)
class WindParams:
    """Mean wind (constant, then steps) plus first-order Gauss-Markov turbulence per axis."""

    constant_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    steps: tuple[WindStep, ...] = ()
    turbulence_mps: float = spec(0.0, ge=0.0)  # RMS of the turbulent component, each axis
    turbulence_length_m: float = spec(50.0, gt=0.0)  # correlation length; time constant = L / max(|mean|, 1 m/s)


@dataclass(frozen=True)
class NoiseParams:
    """White Gaussian noise (1 sigma) on the estimates the autopilot uses and streams."""

    enabled: bool = True
    position_m: float = spec(0.02, ge=0.0)
    velocity_mps: float = spec(0.02, ge=0.0)
    attitude_rad: float = spec(math.radians(0.2), ge=0.0)
    gyro_radps: float = spec(0.003, ge=0.0)
    accel_mps2: float = spec(0.05, ge=0.0)
    payload_angle_rad: float = spec(math.radians(0.2), ge=0.0)
    payload_angle_bias_rad: tuple[float, float] = (0.0, 0.0)  # constant sensor bias (N, E)
    # HIGHRES_IMU's specific force (body FRD): white noise accel_mps2 plus the airframe's vibration
    # left after PX4's IMU low-pass (broadband at the 50 Hz stream rate; 0.1 m/s^2 RMS is a well
    # mounted flight controller, PX4's vibration guide calls several m/s^2 raw a problem) and the
    # residual bias after calibration (EKF2 tracks biases of this size, a few 0.01 m/s^2)
    imu_vibration_mps2: float = spec(0.1, ge=0.0)
    accel_bias_mps2: tuple[float, float, float] = (0.03, -0.02, 0.05)


@dataclass(frozen=True)
class InitialState:
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # NED from home; D=0 is the ground
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    payload_angles_rad: tuple[float, float] = (0.0, 0.0)  # projected (theta_N, theta_E), link 1
    payload_angles2_rad: tuple[float, float] = (0.0, 0.0)  # link 2 (double pendulum)


@dataclass(frozen=True)
class HomeParams:
    """Geodetic home used for GLOBAL_POSITION_INT and HOME_POSITION (PX4 SITL's default)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


# PX4 mode names as in swingdamp.sim.autopilot.NavState (checked there): triggers and targets of events.
PX4_MODE_NAMES = ("POSCTL", "AUTO_TAKEOFF", "AUTO_LOITER", "AUTO_RTL", "AUTO_LAND", "OFFBOARD")
BATTERY_LEVELS = ("low", "critical", "emergency")  # PX4's battery_status warning levels, in order
FENCES = ("max_distance", "max_altitude", "custom")  # which geofence is breached (GF_MAX_HOR_DIST, ..)


class EventKind(str, enum.Enum):
    """What happens at a scenario event: someone other than the companion takes the vehicle, or
    one of PX4's failsafes does (swingdamp.sim.autopilot models each as PX4's commander does)."""

    RC_MODE_SWITCH = "rc_mode_switch"  # the safety pilot flips the RC mode switch (to `mode`)
    GCS_MODE = "gcs_mode"  # a ground station's DO_SET_MODE (to `mode`), through the commander
    RC_LOSS = "rc_loss"  # the RC link goes silent: after COM_RC_LOSS_T, PX4's RC-loss failsafe
    BATTERY_LOW = "battery_low"  # the battery falls below a warning `level`: COM_LOW_BAT_ACT
    GEOFENCE_BREACH = "geofence_breach"  # the vehicle breaches a `fence`: GF_ACTION
    DISARM = "disarm"  # a ground station's forced disarm (ARM_DISARM 0 with 21196), in the air too


_DEFAULT_EVENT_MODE = {EventKind.RC_MODE_SWITCH: "POSCTL", EventKind.GCS_MODE: "AUTO_LOITER"}


@dataclass(frozen=True)
class PilotEvent:
    """One ``[[events]]`` entry, fired once. Trigger: either at vehicle time ``at_s``, or
    ``after_s`` seconds after the ``count``-th entry into PX4 mode ``after_mode`` (an entry is a
    change into that mode; the Hold the vehicle boots in is none). Checked at the commander's
    50 Hz, so an event fires within 20 ms after its time."""

    kind: EventKind
    at_s: float = spec(math.nan, ge=0.0)  # s, vehicle time; NaN: triggered by after_mode instead
    after_mode: str = spec("", choices=PX4_MODE_NAMES)  # "": triggered by at_s instead
    count: int = spec(1, ge=1)  # the count-th entry into after_mode
    after_s: float = spec(0.0, ge=0.0)  # s after that entry
    mode: str = spec("", choices=PX4_MODE_NAMES)  # rc_mode_switch (default POSCTL), gcs_mode (AUTO_LOITER)
    level: str = spec("low", choices=BATTERY_LEVELS)  # battery_low only
    fence: str = spec("max_distance", choices=FENCES)  # geofence_breach only

    @property
    def target_mode(self) -> str:
        """The PX4 mode name a mode-switch event asks for ("" for the other kinds)."""
        return self.mode or _DEFAULT_EVENT_MODE.get(self.kind, "")

    def describe(self) -> str:
        """A short human line: ``rc_mode_switch POSCTL 15 s after OFFBOARD #1``."""
        what = {EventKind.RC_MODE_SWITCH: f" {self.target_mode}", EventKind.GCS_MODE: f" {self.target_mode}",
                EventKind.BATTERY_LOW: f" {self.level}", EventKind.GEOFENCE_BREACH: f" {self.fence}"}
        when = f"at {self.at_s:g} s" if self.after_mode == "" else \
            f"{self.after_s:g} s after {self.after_mode} #{self.count}"
        return f"{self.kind.value}{what.get(self.kind, '')} {when}"


# The Honeybee's PX4 flight-control settings as its shared no-load ULog records them
# (log_120_no_load_velocity_steps.ulg; swingdamp.sim.ulog_params.plant_params of its parameters, the float32
# noise rounded away; MPC_JERK_MAX 8 has no counterpart in the plant). A named profile, not the
# default (issue 29, item 2: ``Scenario(px4=HONEYBEE_ULOG_PX4)``): with it the replay of the
# l = 1 m flight still swings less than the real one (benchmarks/sim_to_real.py).
HONEYBEE_ULOG_PX4: tuple[tuple[str, float], ...] = (
    ("MPC_XY_VEL_P_ACC", 1.5925), ("MPC_XY_VEL_I_ACC", 0.79624), ("MPC_XY_VEL_D_ACC", 0.3185),
    ("MC_ROLL_P", 10.0), ("MC_PITCH_P", 10.0), ("MC_YAW_P", 1.0),
    ("MC_ROLLRATE_P", 0.06), ("MC_ROLLRATE_I", 0.2), ("MC_ROLLRATE_D", 0.0017),
    ("MC_PITCHRATE_P", 0.06), ("MC_PITCHRATE_I", 0.2), ("MC_PITCHRATE_D", 0.0017),
    ("MC_YAWRATE_P", 0.15), ("MC_YAWRATE_I", 0.2), ("MC_YAWRATE_D", 0.0),
    ("MPC_THR_HOVER", 0.27), ("MPC_ACC_HOR", 3.0), ("IMU_GYRO_CUTOFF", 30.0),
)


# The Honeybee as the shared real flights show it (issue 29, item 2; benchmarks/sim_to_real.py
# --vehicle as-flown), a named vehicle, not the default:
# - mass: the payload pulls the vehicle 0.72x as hard as m_p / 0.796 kg predicts, alike on both
#   single-pendulum flights (the vehicle's acceleration regressed on its acceleration setpoint
#   through the tilt lag, g * theta and v: 0.281 / 0.377 on l = 2 m, 0.174 / 0.251 on l = 1 m; the
#   regression recovers the plant's own ratio within 5 %). 0.3 / 0.281 and 0.2 / 0.174 are 1.07 and
#   1.15 kg; 1.11 is their mean: the vehicle with its payload rig, or a cable attached below the
#   centre of mass (which the plant does not model) - the data do not tell which;
# - roll and pitch inertia x3 and a 30 ms motor time constant: the no-load ULog's tilt response to
#   its thrust setpoint (--check-attitude) peaks at 1.13 near 2 Hz with -131 deg at 3 Hz; the
#   default vehicle's is overdamped (0.83 at 2 Hz, -93 deg at 3 Hz), these two give 1.22 and -133
#   (they do not move the replayed swing: the mass does).
#   The ULog's MPC_THR_HOVER 0.27 is no-load; the payload flights' hover thrust is not recorded.
HONEYBEE_AS_FLOWN = VehicleParams(mass_kg=1.11, inertia_kgm2=(3 * 9.305e-4, 3 * 1.326e-3, 1.95e-3),
                                  motor_time_constant_s=0.03)


@dataclass(frozen=True)
class Scenario:
    """Everything the plant needs to start. `px4` overrides PX4 parameter defaults by name.
    `has_rc`: a safety pilot's RC link is connected (PX4 has manual control: offboard loss then
    goes to Position mode, and RC events are possible). `events`: the pilot, a ground station
    or PX4's failsafes taking the vehicle, at a time or a condition (:class:`PilotEvent`)."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    payload: PayloadParams = field(default_factory=PayloadParams)
    wind: WindParams = field(default_factory=WindParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    initial: InitialState = field(default_factory=InitialState)
    home: HomeParams = field(default_factory=HomeParams)
    px4: tuple[tuple[str, float], ...] = ()
    has_rc: bool = False
    events: tuple[PilotEvent, ...] = ()  # [[events]], validated by swingdamp.sim.scenario
    seed: int = spec(0, ge=0)
    physics_rate_hz: int = spec(1000, ge=500)
    name: str = "default"
