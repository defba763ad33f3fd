"""Per-step compute time of the controllers (issue 6: unconstrained MPC median <= 20 us,
constrained p99 <= 0.5 ms, >= 100x faster than do-mpc; issue 15: a benchmark that saturates,
constrained p99 <= 200 us and median <= 50 us there, p99 <= 150 us on today's loop).

Today's loop: a closed loop recorded in lockstep on S1 (l = 2 m, m_p = 0.3 kg, noise on),
velocity steps flown by the constrained MPC through the damping stage; its measurements (v,
theta, v_sp) are replayed through fresh controllers, one axis each, timing every step: LQR,
unconstrained MPC, constrained MPC (Np = 166, Nc = 116, the acceleration bound set so that it
is active in a few per cent of the steps) with each QP solver.

Saturating loops: 2 m/s steps flown with tight bounds (|a| <= 0.6 m/s^2, slew <= 1.5 m/s^3) on
S1 and on S4 (the double pendulum), recorded the same way; a bound is active in about a third
of the flown ticks. Closed loops: the MPC with each solver flies the demo's steps on S1 and S4
(default bounds), for the figures the choice of solver must not cost.
Replayed with OSQP, DAQP, and DAQP on 20 move blocks. do-mpc (``pip install -e '.[bench]'``)
solves the same constrained problem with its default IPOPT for a sample of the same steps.

The flight path (issue "Real time on a companion computer"): a two-axis flight (steps at 30 deg
from North, the plan's default bounds) recorded in lockstep, replayed the way the damping stage
calls its controller each tick (``TwoAxis.step(Measurement, reference)``, both axes, and the
swing estimator's ``apply(sample)`` for a flight without a payload sensor): the TwoAxis MPC
(DAQP on 20 move blocks, with its Kalman filters), the TwoAxis LQR and the swing estimator, each
tick's wall time (``last_compute_s``, perf_counter, what the stage logs) and CPU time
(time.thread_time_ns around the call: what a slower computer scales, free of the scheduling
jitter that ``/work/shared/tools/slow-cpu`` adds); median, p99 and max in us.
``--flight-path`` runs only that section (last line ``flight-path MPC p99 cpu us: X``).
Last line: ``saturating constrained p99 us: X`` for the MPC's default (DAQP on 20 move blocks).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from swingdamp.control.base import Measurement, TwoAxis  # noqa: E402
from swingdamp.control.lqr import AxisLQR  # noqa: E402
from swingdamp.control.swing_estimator import SwingEstimator  # noqa: E402
from swingdamp.control.mpc import AxisMPC, MPCSettings  # noqa: E402
from swingdamp.fit.model import ModelKind  # noqa: E402
from swingdamp.fit.physical import params_from_model  # noqa: E402
from swingdamp.fit.pipeline import fit_logs  # noqa: E402
from swingdamp.logs import read_log  # noqa: E402
from swingdamp.sim.lockstep import run_lockstep  # noqa: E402
from swingdamp.plan.flight_plan import plan_from_mapping  # noqa: E402
from swingdamp.link.session import Sample  # noqa: E402
from swingdamp.sim.params import PayloadParams, Scenario  # noqa: E402
from swingdamp.sim.scenario import load_scenario  # noqa: E402
from tests.id_flights import id_flight, id_plan  # noqa: E402

STEPS = [[1.0, 12.0], [0.0, 12.0], [-1.0, 12.0], [0.0, 12.0], [1.5, 12.0], [0.0, 12.0]]
BIG_STEPS = [[2.0, 8.0], [0.0, 8.0], [-2.0, 8.0], [0.0, 8.0]]
TIGHT = {"a_max_mps2": 0.6, "slew_mps3": 1.5}


def recorded_loop(sc: Scenario, dmdc, steps=STEPS, tight: bool = False) -> dict[str, np.ndarray]:
    """The constrained MPC (|a| <= 4, slew 20; ``tight``: TIGHT) flying ``steps`` in lockstep;
    (v, theta, v_sp, a) and the share of ticks at which a bound was active."""
    safety = {"geofence_radius_m": 60.0}
    mpc = {}
    if tight:
        safety["max_acceleration_mps2"] = TIGHT["a_max_mps2"]
        mpc["slew_mps3"] = TIGHT["slew_mps3"]
    plan = plan_from_mapping({"name": "control_step", "safety": safety,
                              "damping": {"controllers": ["MPC"], "steps": steps, "settle_s": 3.0, "mpc": mpc}})
    with tempfile.TemporaryDirectory() as out:
        result = run_lockstep(plan, sc, Path(out), models={ModelKind.DELAY: dmdc}, report=False)
        if result.status.value != "ok":
            raise SystemExit(f"the recorded flight failed: {result.status_text}")
        log = read_log(result.damping[0].log)
    refs = np.array([0.0] + [v for v, _ in steps])
    flown = log["step"] > 0
    return {"v": log["v_n"], "theta": log["theta_n"], "v_sp": refs[log["step"].astype(int)],
            "a": np.where(flown, log["sp_a_n"], log["a_n_sp"]),
            "active": float(np.mean(log["n_qp"][flown] >= 2)) if "n_qp" in log.data else float("nan")}


def timings(ctl, v, th, r) -> np.ndarray:
    ctl.reset()
    out = np.empty(len(v))
    for k in range(len(v)):
        t0 = time.perf_counter()
        ctl.step(v[k], th[k], r[k])
        out[k] = time.perf_counter() - t0
    return out * 1e6


def summary(name: str, us: np.ndarray) -> None:
    print(f"{name:34} median {np.median(us):8.1f} us   p99 {np.percentile(us, 99):8.1f} us   "
          f"max {us.max():8.1f} us   ({len(us)} steps)", flush=True)


def do_mpc_times(model, settings: MPCSettings, v, th, r, n: int) -> np.ndarray | None:
    try:
        import do_mpc
    except ImportError:
        print("do-mpc is not installed (pip install do-mpc): no peer comparison", flush=True)
        return None
    A, B = model.A, model.B
    nx = A.shape[0]
    m = do_mpc.model.Model("discrete")
    x = m.set_variable("_x", "x", shape=(nx, 1))
    u = m.set_variable("_u", "u", shape=(1, 1))
    ref = m.set_variable("_tvp", "ref")
    m.set_rhs("x", A @ x + B @ u)
    m.setup()
    mpc = do_mpc.controller.MPC(m)
    mpc.settings.n_horizon = settings.Np
    mpc.settings.t_step = model.ts
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    wv, _, wtd = settings.w_y
    theta_dot = (x[1] - x[3]) / model.ts
    lterm = (wv * (ref - x[0])) ** 2 + (wtd * theta_dot) ** 2 + (settings.w_u * u[0]) ** 2
    mpc.set_objective(lterm=lterm, mterm=(wv * (ref - x[0])) ** 2)
    mpc.set_rterm(u=settings.w_du ** 2)
    mpc.bounds["lower", "_u", "u"] = -settings.a_max_mps2 - model.u_trim[0]
    mpc.bounds["upper", "_u", "u"] = settings.a_max_mps2 - model.u_trim[0]
    tvp = mpc.get_tvp_template()
    state = {"r": 0.0}

    def tvp_fun(t_now):
        for k in range(settings.Np + 1):
            tvp["_tvp", k, "ref"] = state["r"]
        return tvp
    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    x0 = np.zeros((nx, 1))
    mpc.x0 = x0
    mpc.set_initial_guess()
    out = []
    hist = np.zeros(nx)
    for k in range(n):
        hist = np.concatenate([[v[k] - model.y_trim[0], th[k] - model.y_trim[1]], hist[:-2]])
        state["r"] = r[k] - model.y_trim[0]
        t0 = time.perf_counter()
        mpc.make_step(hist.reshape(-1, 1))
        out.append(time.perf_counter() - t0)
    return np.array(out) * 1e6


def constrained_runs(dmdc, settings: MPCSettings, v, th, r, label: str) -> dict[str, np.ndarray]:
    """The constrained MPC with each solver on one recorded loop: timings per step."""
    out = {}
    for name, kw in (("OSQP", {"qp_solver": "osqp", "move_blocks": None}),
                     ("DAQP", {"qp_solver": "daqp", "move_blocks": None}),
                     ("DAQP, 20 move blocks", {"qp_solver": "daqp", "move_blocks": 20})):
        ctl = AxisMPC(dmdc, dataclasses.replace(settings, **kw))
        us = timings(ctl, v, th, r)
        summary(f"{label}: {name}", us)
        print(f"    QP solved in {ctl.qp_solves} of {len(v)} steps ({ctl.qp_solves / len(v):.1%}), "
              f"fallbacks {ctl.fallbacks}", flush=True)
        out[name] = us
    return out


def closed_loops(models: dict) -> None:
    """The MPC with each solver flying the demo's first two steps on S1 and S4 in lockstep:
    swing settling (periods of the first mode) and overshoot on the first step."""
    for label, (scen, dmdc, period) in models.items():
        for name, mpc in (("OSQP", {"solver": "osqp", "move_blocks": 0}), ("DAQP", {"solver": "daqp", "move_blocks": 0}),
                          ("DAQP, 20 move blocks", {"solver": "daqp", "move_blocks": 20})):
            plan = plan_from_mapping({"name": "closed_loop", "damping": {
                "controllers": ["MPC"], "steps": [[1.0, 20.0], [-1.0, 20.0]], "settle_s": 5.0, "mpc": mpc}})
            with tempfile.TemporaryDirectory() as out:
                res = run_lockstep(plan, scen, Path(out), models={ModelKind.DELAY: dmdc}, report=False)
            first = res.controllers["MPC"]
            print(f"closed loop {label}, {name:21}: {res.status_text:3} swing settled in "
                  f"{first['swing_settling_s'] / period:.2f} periods, overshoot {first['overshoot']:.1%}, "
                  f"peak swing {first['peak_theta_deg']:.1f} deg", flush=True)


FLIGHT_DIRECTION_DEG = 30.0


def recorded_flight(sc: Scenario, dmdc, steps=STEPS) -> tuple[list, list, list]:
    """The default constrained MPC flying ``steps`` at FLIGHT_DIRECTION_DEG in lockstep, as the
    damping stage saw it: per tick the Measurement, the reference (N, E) and the Sample."""
    plan = plan_from_mapping({"name": "control_step_flight", "safety": {"geofence_radius_m": 60.0},
                              "damping": {"controllers": ["MPC"], "steps": steps, "settle_s": 3.0,
                                          "direction_deg": FLIGHT_DIRECTION_DEG}})
    with tempfile.TemporaryDirectory() as out:
        result = run_lockstep(plan, sc, Path(out), models={ModelKind.DELAY: dmdc}, report=False)
        if result.status.value != "ok":
            raise SystemExit(f"the recorded flight failed: {result.status_text}")
        log = read_log(result.damping[0].log)
    c, s_ = math.cos(math.radians(FLIGHT_DIRECTION_DEG)), math.sin(math.radians(FLIGHT_DIRECTION_DEG))
    refs = np.array([0.0] + [v for v, _ in steps])[log["step"].astype(int)]
    col = {k: np.asarray(log[k], dtype=float) for k in ("t", "t_meas", "v_n", "v_e", "v_d", "p_n", "p_e", "p_d",
                                                          "theta_n", "theta_e", "roll", "pitch", "yaw", "thrust",
                                                          "sp_a_n", "sp_a_e", "a_n_sp", "a_e_sp", "a_d_sp", "f_x",
                                                          "f_y", "f_z")}
    ms, rs, samples = [], [], []
    for k in range(len(refs)):
        g = {name: float(a[k]) for name, a in col.items()}
        ms.append(Measurement(g["t"], g["v_n"], g["v_e"], g["theta_n"], g["theta_e"]))
        rs.append((float(refs[k]) * c, float(refs[k]) * s_))
        acc = tuple(g[f"sp_a_{a}"] if math.isfinite(g[f"sp_a_{a}"]) else g[f"a_{a}_sp"] for a in "ne")
        samples.append(Sample(t_s=g["t"], t_meas_s=g["t_meas"], position_ned=(g["p_n"], g["p_e"], g["p_d"]),
                              velocity_ned=(g["v_n"], g["v_e"], g["v_d"]), attitude_rpy=(g["roll"], g["pitch"], g["yaw"]),
                              thrust=g["thrust"], acc_sp_ned=(*acc, g["a_d_sp"]),
                              payload_angles=(g["theta_n"], g["theta_e"]), mode="OFFBOARD", armed=True, landed_state=2,
                              specific_force=(g["f_x"], g["f_y"], g["f_z"])))
    return ms, rs, samples


def tick_times(ctl, ms, rs, reps: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(wall, cpu) us per tick of a TwoAxis controller replayed as the damping stage steps it."""
    wall, cpu = [], []
    for _ in range(reps):
        ctl.reset()
        for m, ref in zip(ms, rs):
            c0 = time.thread_time_ns()
            ctl.step(m, ref)
            cpu.append(time.thread_time_ns() - c0)
            wall.append(ctl.last_compute_s)
    return np.array(wall) * 1e6, np.array(cpu) * 1e-3


def estimator_times(est, samples, reps: int = 3) -> tuple[np.ndarray, np.ndarray]:
    wall, cpu = [], []
    for _ in range(reps):
        est.reset()
        for s in samples:
            c0 = time.thread_time_ns()
            t0 = time.perf_counter()
            est.apply(s)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time_ns() - c0)
    return np.array(wall) * 1e6, np.array(cpu) * 1e-3


def tick_summary(name: str, wall: np.ndarray, cpu: np.ndarray) -> None:
    print(f"{name:34} wall median {np.median(wall):7.1f} p99 {np.percentile(wall, 99):7.1f} max {wall.max():8.1f} us | "
          f"cpu median {np.median(cpu):7.1f} p99 {np.percentile(cpu, 99):7.1f} max {cpu.max():8.1f} us "
          f"({len(wall)} ticks)", flush=True)


def flight_path(sc: Scenario, dmdc, grey) -> float:
    """The per-tick compute of the flight path (see the module's docstring); the MPC's CPU p99."""
    ms, rs, samples = recorded_flight(sc, dmdc)
    print(f"flight path: {len(ms)} ticks at {FLIGHT_DIRECTION_DEG:g} deg from North", flush=True)
    out = {}
    for label, a_max, slew in (("", 4.0, 20.0), (", tight", TIGHT["a_max_mps2"], TIGHT["slew_mps3"])):
        st = MPCSettings(a_max_mps2=a_max, slew_mps3=slew)  # the plan's defaults (factory.build_controller), or tight
        mpc = TwoAxis("MPC", AxisMPC(dmdc, st), AxisMPC(dmdc, st, u_trim=0.0, y_trim=np.zeros(2)), max_acc_mps2=a_max)
        wall, cpu = tick_times(mpc, ms, rs)
        out[label] = cpu
        tick_summary(f"flight path: TwoAxis MPC + Kalman{label}", wall, cpu)
        print(f"    |a| <= {a_max:g}, slew <= {slew:g}: QP solved at {(mpc.north.qp_solves + mpc.east.qp_solves) / (6 * len(ms)):.1%}"
              f" of the axis-ticks", flush=True)
    cpu = out[""]
    p = params_from_model(grey)
    lqr = TwoAxis("LQR", AxisLQR(p, 0.03, theta_trim=float(grey.y_trim[1])), AxisLQR(p, 0.03), max_acc_mps2=4.0)
    tick_summary("flight path: TwoAxis LQR", *tick_times(lqr, ms, rs))
    est = SwingEstimator(p, p, 0.03, grey.params.get("accelerometer"), grey.params.get("hover_thrust"))
    tick_summary("flight path: swing estimator", *estimator_times(est, samples))
    return float(np.percentile(cpu, 99))


def main() -> None:
    sc = Scenario(payload=PayloadParams(mass_kg=0.3, cable_length_m=2.0), seed=11)
    log = id_flight(0.3, 2.0, seed=11)
    dmdc, _ = fit_logs([log], "dmdc")
    grey, _ = fit_logs([log], "greybox")
    print(f"models: DMDc q = {dmdc.n_delays}, p = {dmdc.params.get('svd_rank')} ({dmdc.n_states} states); grey box "
          f"l = {grey.params['cable_length_m']:.3f} m", flush=True)
    p99_flight = flight_path(sc, dmdc, grey)
    if "--flight-path" in sys.argv[1:]:
        print(f"flight-path MPC p99 cpu us: {p99_flight:.1f}")
        return
    run = recorded_loop(sc, dmdc)
    v, th, r = run["v"], run["theta"], run["v_sp"]
    a_bound = float(np.percentile(np.abs(run["a"]), 96))
    print(f"today's loop: {len(v)} steps; bound for the constrained MPC: |a| <= {a_bound:.2f} m/s^2", flush=True)
    lqr = AxisLQR(params_from_model(grey), 0.03, theta_trim=float(grey.y_trim[1]))
    summary("LQR", timings(lqr, v, th, r))
    summary("MPC unconstrained", timings(AxisMPC(dmdc, MPCSettings(move_blocks=None)), v, th, r))
    today = constrained_runs(dmdc, MPCSettings(a_max_mps2=a_bound, slew_mps3=1e3), v, th, r, "today")

    s4 = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "s4_double_pendulum.toml")
    with tempfile.TemporaryDirectory() as out:
        res = run_lockstep(id_plan(2021, 30), s4, Path(out), report=False)
        dmdc4, _ = fit_logs([read_log(res.log)], "dmdc", stabilise=True)
        grey4, _ = fit_logs([read_log(res.log)], "greybox")  # the first mode's pendulum
    closed_loops({"S1": (sc, dmdc, 1.0 / params_from_model(grey).swing_frequency_hz),
                  "S4": (s4, dmdc4, 1.0 / params_from_model(grey4).swing_frequency_hz)})
    tight = MPCSettings(**TIGHT)  # the solver and the blocking are set per run
    sat = {}
    for label, scen, model in (("S1 saturating", sc, dmdc), ("S4 saturating", s4, dmdc4)):
        loop = recorded_loop(scen, model, BIG_STEPS, tight=True)
        print(f"{label}: {len(loop['v'])} steps, 2 m/s steps at |a| <= {TIGHT['a_max_mps2']} m/s^2, slew <= "
              f"{TIGHT['slew_mps3']} m/s^3: a bound active in {loop['active']:.0%} of the flown ticks", flush=True)
        for name, us in constrained_runs(model, tight, loop["v"], loop["theta"], loop["v_sp"], label).items():
            sat.setdefault(name, []).append(us)
        if label.startswith("S1"):
            sat_loop = loop
    sat = {k: np.concatenate(v) for k, v in sat.items()}
    for name, us in sat.items():
        summary(f"saturating, both loops: {name}", us)
    peer = do_mpc_times(dmdc, tight, sat_loop["v"], sat_loop["theta"], sat_loop["v_sp"], n=60)
    chosen = sat["DAQP, 20 move blocks"]  # the MPC's default (swingdamp.control.defaults)
    if peer is not None:
        summary("do-mpc (IPOPT), same problem", peer)
        print(f"the default (DAQP, 20 blocks) vs do-mpc on the saturating loop: median {np.median(peer) / np.median(chosen):.0f}x faster; "
              f"p99 vs do-mpc median: {np.median(peer) / np.percentile(chosen, 99):.0f}x", flush=True)
    print(f"today's constrained p99 us (DAQP, 20 blocks): {np.percentile(today['DAQP, 20 move blocks'], 99):.1f}")
    print(f"saturating constrained median us: {np.median(chosen):.1f}")
    print(f"saturating constrained p99 us: {np.percentile(chosen, 99):.1f}")


if __name__ == "__main__":
    main()
