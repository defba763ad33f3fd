"""The MPC's settings: one class for the plan's ``[damping.mpc]`` table and the controller.

The plan's keys (:data:`PLAN_KEYS`, ``flightplans/reference.toml``) are fields with their bounds
(:func:`tomlschema.spec`, checked when a plan is loaded); the design sets the rest (the bound
on |a| from ``safety.max_acceleration_mps2``, the input delay from the link's round trip), and
the estimator's and solver's constants are defaults of the controller. Defaults: the seed's
Table 5.2 (:mod:`swingdamp.control.defaults`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swingdamp.control import defaults
from swingdamp._tomlschema import spec

# [damping.mpc] key -> field (the plan says "solver", the controller "qp_solver")
PLAN_KEYS = {"Np": "Np", "Nc": "Nc", "w_y": "w_y", "w_u": "w_u", "w_du": "w_du", "b_ud": "b_ud",
             "constrained": "constrained", "slew_mps3": "slew_mps3", "solver": "qp_solver",
             "move_blocks": "move_blocks", "model": "model", "preview": "preview"}
# The plan's MPC previews the time-optimal transfer (swingdamp.control.min_time.TransferProfiles)
# over its horizon instead of a step of the reference (AxisMPC's ``preview``, built by
# swingdamp.design.factory on a local link with measured swing angles): the transfers keep
# PREVIEW_ACC_SHARE of the plan's |a| bound and, when nonzero, a peak swing of PREVIEW_SWING_DEG
# (deg; a double pendulum's own fit: min_time.DOUBLE_PENDULUM_SWING_DEG), planned on the axis's
# grey box (PREVIEW_MODEL "greybox", the model T* is taken on) when one was fitted, else on the
# MPC's own delay model. With a preview the outputs' weights w_y are scaled by
# PREVIEW_OUTPUT_WEIGHT_SCALE: the reference does the transfer, and the feedback answers the models'
# mismatch and the noise (as MinTime's gentler LQR). Measured, benchmarks/physical_limit.py
# --points 0.3/2,S4, noise on, transfer / T* of the MPC: no preview 2.41 / 2.11; greybox, scale
# 1: 1.78 / 2.38 (S4 at 8 deg: 2.69); 0.3: 1.83 / 1.26; 0.1: 1.11 / 1.06 (whole grid 1.06-1.21);
# "own" model, scale 1, 8 deg: 2.32 / 2.50 (its state, the outputs' last q samples, must be
# still for a whole window at the end: T* on it 2.4 s against 1.5 s on the grey box)
PREVIEW = True  # the plan's default (``[damping.mpc] preview``; false: steps of the reference, as before)
PREVIEW_ACC_SHARE = 0.9
# and this share of the plan's slew bound: a transfer on the bound itself made the MPC's feedback
# push its moves over it in about 8 % of the damping ticks, each a QP solve (the MPC's in-flight
# compute p99 423 us of CPU here, 1459 us scaled to the slow machine, benchmarks/realtime.py)
PREVIEW_SLEW_SHARE = 0.9
PREVIEW_SWING_DEG = 8.0
PREVIEW_MODEL = "greybox"  # the model the transfers are planned on: "greybox" (when fitted) or "own"
PREVIEW_OUTPUT_WEIGHT_SCALE = 0.1
# a plan's slew bound when it gives none (the bare controller's is inf: no bound)
PLAN_DEFAULTS = {"slew_mps3": defaults.MPC_SLEW_MPS3}
# A swing from the payload's own position (``position:SYSID``) is the difference of two position
# estimates over the line length, and that difference wanders: ArduPilot SITL's EKF against the
# simulator's truth by 0-2 cm over seconds (docs/ardupilot-sitl.md, fact 15 and after), our plant's
# vehicle position carries 2 cm of white noise that the payload-position filter turns into a slow
# error (autocorrelation 0.37 after 1.5 s). Taken for swing, a slow false swing of half a degree
# moves the MPC's velocity by 0.1 m/s over seconds (the return step on 0.3 kg / 1 m: SITL's true
# swing 4.55 periods, ours on the plant 5.98 on the companion's swing). So for a position source
# the swing's bias (the estimator's d_theta) is a random walk of this many metres per sqrt(s) over
# the line length l: per tick bias_noise = POSITION_WANDER ** 2 * Ts / l ** 2 (1.1e-6 on 1 m at
# 0.03 s; 1.8 cm in 10 s, SITL's wander), never below the sensor's 1e-8
POSITION_WANDER_M_PER_SQRT_S = 0.006


@dataclass(frozen=True)
class MPCSettings:
    """Horizons (ticks), weights, bounds and the estimator's noises of :class:`swingdamp.control.mpc.AxisMPC`."""

    Np: int = spec(defaults.MPC_NP, ge=1, le=1000)
    Nc: int = spec(defaults.MPC_NC, ge=1, le=1000)
    w_y: tuple[float, float, float] = spec(defaults.MPC_W_Y, ge=0.0)  # on [v, theta, theta_dot]
    w_u: float = spec(defaults.MPC_W_U, ge=0.0)
    w_du: float = spec(defaults.MPC_W_DU, gt=0.0)
    b_ud: float = spec(defaults.MPC_B_UD, gt=0.0)
    # bound |a| by a_max_mps2 and the setpoint's rate by slew_mps3 (the QP); False: the unconstrained gain
    constrained: bool = True
    slew_mps3: float = spec(math.inf, gt=0.0)  # bound on the setpoint's rate of change (m/s^3); inf = none
    qp_solver: str = spec(defaults.MPC_SOLVER, choices=("daqp", "osqp"))  # the QP's solver (swingdamp.control.qp)
    # the Nc moves grouped into this many blocks of growing length; 0 or None: all free
    move_blocks: int = spec(defaults.MPC_MOVE_BLOCKS, ge=0, le=1000)
    model: str = spec("dmdc", choices=("dmdc", "havok"))  # the fitted model the plan's MPC flies on
    preview: bool = PREVIEW  # preview the time-optimal transfers where the design allows (PREVIEW above)
    # set by the design, not by the plan
    a_max_mps2: float = math.inf  # input bound (absolute setpoint, m/s^2); inf = none
    # Ticks between computing a move and the autopilot acting on it. The identified model's
    # input is the autopilot's own acceleration setpoint at the tick; a setpoint sent at tick k
    # reaches the position loop (50 Hz) some 5-25 ms later, so over MAVLink the move is planned
    # for the state one tick ahead (a Smith-predictor step).
    input_delay_steps: int = 1
    # the controller's constants
    osqp_max_iter: int = 4000  # the QP's budget, in iterations (never in seconds: deterministic)
    process_noise: float = 1e-6  # Kalman: one-step model error variance of the outputs
    # the input disturbance's random walk (per tick): 1e-4 tracked part of a short cable's swing
    # (0.8 Hz at 0.5 m) as disturbance and rang (residual swing 0.4-0.8 deg); 1e-5 does not, and
    # still takes out a 2 m/s wind step within 6 s
    disturbance_noise: float = 1e-5
    bias_noise: float = 1e-8  # the swing-angle sensor's bias drifts very slowly
    measurement_noise: tuple[float, float] = (0.02 ** 2, math.radians(0.2) ** 2)

    @property
    def bounds(self) -> tuple[float, float]:
        """(|a| bound m/s^2, slew bound m/s^3) the controller applies: (inf, inf) unless constrained."""
        return (self.a_max_mps2, self.slew_mps3) if self.constrained else (math.inf, math.inf)

    @property
    def bounded(self) -> bool:
        """A bound applies: the controller solves the QP when it is active."""
        return any(math.isfinite(b) for b in self.bounds)

    def plan_dict(self) -> dict:
        """The ``[damping.mpc]`` keys and values (the logs' sidecars hold the plan so)."""
        return {key: getattr(self, name) for key, name in PLAN_KEYS.items()}
