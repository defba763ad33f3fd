"""Per-step compute time of the controllers (issue 6 targets: unconstrained MPC median <= 20 us,
constrained p99 <= 0.5 ms, constrained >= 100x faster than do-mpc).

A closed loop is recorded in lockstep on scenario S1 (l = 2 m, m_p = 0.3 kg, noise on): velocity
steps flown by the constrained MPC through the damping stage (the product's flight loop); its
measurements (v, theta, v_sp) from the flight log are then replayed through
fresh controllers, one axis each, timing every step: LQR, unconstrained MPC, constrained MPC
(Np = 166, Nc = 116, acceleration bound set so that it is active in a few per cent of the
steps). do-mpc (``pip install do-mpc``, benchmark only) solves the same constrained problem
on the same model with its default IPOPT solver for a sample of the same steps.
Last line: ``constrained p99 us: X``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from companion.control.lqr import AxisLQR  # noqa: E402
from companion.control.mpc import AxisMPC, MPCSettings  # noqa: E402
from companion.ident.model import ModelKind  # noqa: E402
from companion.ident.physical import params_from_model  # noqa: E402
from companion.ident.pipeline import fit_logs  # noqa: E402
from companion.logs import read_log  # noqa: E402
from companion.mission import run_lockstep  # noqa: E402
from companion.plans import plan_from_mapping  # noqa: E402
from sim.params import PayloadParams, Scenario  # noqa: E402
from tests.id_flights import id_flight  # noqa: E402

STEPS = [[1.0, 12.0], [0.0, 12.0], [-1.0, 12.0], [0.0, 12.0], [1.5, 12.0], [0.0, 12.0]]


def recorded_loop(sc: Scenario, dmdc) -> dict[str, np.ndarray]:
    """The constrained MPC (|a| <= 4, slew 20) flying STEPS in lockstep; (v, theta, v_sp, a)."""
    plan = plan_from_mapping({"name": "control_step", "safety": {"geofence_radius_m": 60.0},
                              "damping": {"controllers": ["MPC"], "steps": STEPS, "settle_s": 3.0}})
    with tempfile.TemporaryDirectory() as out:
        result = run_lockstep(plan, sc, Path(out), models={ModelKind.DELAY: dmdc})
        if result.status.value != "ok":
            raise SystemExit(f"the recorded flight failed: {result.status_text}")
        log = read_log(result.damping[0].log)
    refs = np.array([0.0] + [v for v, _ in STEPS])
    return {"v": log["v_n"], "theta": log["theta_n"], "v_sp": refs[log["step"].astype(int)],
            "a": np.where(log["step"] > 0, log["sp_a_n"], log["a_n_sp"])}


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


def main() -> None:
    sc = Scenario(payload=PayloadParams(mass_kg=0.3, cable_length_m=2.0), seed=11)
    log = id_flight(0.3, 2.0, seed=11)
    dmdc, _ = fit_logs([log], "dmdc")
    grey, _ = fit_logs([log], "greybox")
    print(f"models: DMDc q = {dmdc.params['q']}, p = {dmdc.params['p']} ({dmdc.n_states} states); grey box "
          f"l = {grey.params['cable_length_m']:.3f} m")
    run = recorded_loop(sc, dmdc)
    v, th, r = run["v"], run["theta"], run["v_sp"]
    a_abs = np.abs(run["a"])
    a_bound = float(np.percentile(a_abs, 96))
    print(f"recorded closed loop: {len(v)} steps; bound for the constrained MPC: |a| <= {a_bound:.2f} m/s^2")
    lqr = AxisLQR(params_from_model(grey), 0.03, theta_trim=float(grey.y_trim[1]))
    summary("LQR", timings(lqr, v, th, r))
    summary("MPC unconstrained", timings(AxisMPC(dmdc), v, th, r))
    cons_settings = MPCSettings(a_max_mps2=a_bound, slew_mps3=1e3)
    cons = AxisMPC(dmdc, cons_settings)
    t_cons = timings(cons, v, th, r)
    summary("MPC constrained (OSQP)", t_cons)
    print(f"  OSQP called in {cons.osqp_solves} of {len(v)} steps ({cons.osqp_solves / len(v):.1%}), "
          f"fallbacks {cons.fallbacks}")
    peer = do_mpc_times(dmdc, cons_settings, v, th, r, n=60)
    if peer is not None:
        summary("do-mpc (IPOPT), same problem", peer)
        print(f"constrained MPC vs do-mpc, median: {np.median(peer) / np.median(t_cons):.0f}x faster; "
              f"p99 vs do-mpc median: {np.median(peer) / np.percentile(t_cons, 99):.0f}x")
    print(f"constrained p99 us: {np.percentile(t_cons, 99):.1f}")


if __name__ == "__main__":
    main()
