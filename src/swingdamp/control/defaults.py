"""The controllers' default settings, stated once (plans, the controllers and the docs read
them here). LQR: seed section 5.3; MPC: seed Table 5.2; the slew bound is ours."""

LQR_Q = (0.1, 10.0, 0.0, 100.0)  # on [integral of the velocity error, v, theta, theta_dot]
LQR_R = 13.0
# the seed tuned its LQR and MPC weights on its design payload (m_p 0.2 kg, l 1 m under the
# 0.8 kg Honeybee); they are rescaled from its swing frequency to the payload flown
# (swingdamp.design.swing_scaling)
REFERENCE_SWING_HZ = 0.56

MPC_NP = 166  # prediction horizon (ticks)
MPC_NC = 116  # control horizon (ticks)
MPC_W_Y = (2.0, 0.0, 10.0)  # on [v, theta, theta_dot]
MPC_W_U = 0.1
MPC_W_DU = 10.0
MPC_B_UD = 0.1  # gain of the input disturbance on the v row
MPC_SLEW_MPS3 = 20.0  # bound on the acceleration setpoint's rate of change when constrained
# the Nc moves grouped into blocks of growing length (single ticks first): the constrained QP's
# p99 on the saturating benchmark 214 -> 124 us (DAQP) with the same or better closed loops on S1
# and S4 (benchmarks/control_step.py); 0 / None: every move free
MPC_MOVE_BLOCKS = 20
MPC_SOLVER = "daqp"  # the constrained QP's solver: "daqp" (dense active set) or "osqp"

# the minimum-time controller (swingdamp.control.min_time): its transfers keep this share of
# safety.max_acceleration_mps2 (the rest is the feedback's; on the payload grid T* is the same at
# 3.6 as at 4 m/s^2, the slew bound binds) and, when nonzero, this peak swing (deg). Its ratio is
# taken against T* at its own peak swing, so the bound costs it nothing there, and the transfers
# it flies are less sensitive to the grey box's errors: benchmarks/physical_limit.py
# --noise-free, transfer ratio 1.05-1.82 (6 of 11 points within 1.15) with no bound (peaks
# 10-15 deg), 1.04-1.08 on 9 of 11 with 8 deg (0.3 kg on 2 m 1.79, S4 5.42)
MIN_TIME_ACC_SHARE = 0.9
MIN_TIME_SWING_DEG = 8.0
# ticks from a measurement to the plant acting on the move computed from it, on a local link,
# as the feed-forward sees them (the MPC's input_delay_steps): measured in lockstep (0.2 kg on
# 1 m, sensor noise off), the velocity tracked the reference with an RMS error of 0.048 / 0.035 /
# 0.042 / 0.053 m/s over the transfer for 0 / 1 / 2 / 3 ticks, transfer ratio 2.30 / 1.11 / 1.27
# / 2.39. A link's round trip adds to it as to the LQR's predictor (factory.input_delay_steps)
MIN_TIME_LOCAL_DELAY_TICKS = 1
# its integral weight over the LQR's: the LQR's (the seed's 0.1) integrates over about 10 s
# (K_v / K_z), slow against a 2 % band; the feed-forward leaves the integral the model's drag
# and gain errors to carry, in about 1-3 s with 40 x (steady error 0.011 -> 0.005 m/s, noisy)
MIN_TIME_INTEGRAL_SCALE = 40.0
# the LQR with two degrees of freedom (swingdamp.control.min_time.ResponseProfiles, flown by
# AxisMinTime): a step of the velocity reference is flown as the law's own step response on the
# model (the hold feed-forward, the integral held), tracked by the same gain, with the integral
# on the velocity's error against that response instead of against the step. The seed's law
# winds its integral up over the transient and lets it creep back over its ~10 s time constant
# (K_v / K_z), a 2 % band's worth of velocity for seconds: its velocity settled in 4.5-10 s
# while the swing settled in 1-1.4 T*. Its integral then carries only the model's errors (drag,
# gain, wind), at LQR_INTEGRAL_SCALE x the plan's weight as MinTime's. Measured on the first step,
# noise on, the plan's Q (transfer s / ratio to T*): 0.1 kg on 0.5 m 10.18 / 7.38 plain, 2.14 /
# 1.55 at 1 x, 1.78 / 1.38 at 10 x, 1.39 / 1.13 at 40 x; 0.1 kg on 2 m 6.19 / 2.58, 2.89 / 1.46
# at 40 x; 0.3 kg on 2 m 10.75 / 4.78, 2.83 / 1.52; 0.2 kg on 0.5 m 10.18 / 7.54, 1.36 / 1.13;
# 0.1 kg on 1 m 1.96 / 1.26 at 40 x (100 x: 1.31-1.33 on 2 m, 1.77 on 1 m)
LQR_RESPONSE_REFERENCE = True
LQR_INTEGRAL_SCALE = 40.0
