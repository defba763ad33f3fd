"""Sim-to-real (DESIGN.md section 8, issue 14): does the plant's payload swing like the real one?

Each shared real flight (``$SWINGDAMP_REAL_FLIGHTS`` or ``shared/data/real-flights``) is replayed
through the plant with the same payload (from the file name; the double pendulum as m1 0.2, m2
0.1 kg, l1 0.5, l2 0.62 m): the plant flies the recorded North/East velocity setpoints as OFFBOARD
velocity setpoints under its PX4-like PID. The real flights were taken to be flown with the
thesis's softer identification gains (MPC_XY_VEL_P_ACC 1.5, I 0.3: our plans' identification
gains; PX4's defaults are shown beside them); their own acceleration setpoints say otherwise:
regressed on the velocity error, its integral and the velocity's derivative they give P 1.55-1.58,
I 0.77-0.81, D 0.30-0.33 (R^2 0.98-0.995) on all three payload flights, the shared ULog's
1.59 / 0.80 / 0.32 (``--params-from`` prints this per flight). The plant's payload drag and cable damping are its scenario
defaults (``--drag``/``--damping`` override them; ``--calibrate`` searches them, the method the
defaults were chosen by).

Figures per flight and gains:
- v NMAE, theta NMAE: MAE of v_N and theta_N over the flight over the recorded range (the real
  angle's mean, the sensor's bias, removed);
- theta corr: correlation of the swing angles;
- peak: the largest |theta| (deg), plant / real;
- f, zeta: the swing mode's frequency and damping ratio, plant / real, measured the same way on
  both (:func:`swingdamp.fit.swing_mode.fit_swing_mode`, the swing driven by the measured
  acceleration);
- from 10 s: corr and peak error past the record's first step (the real payload enters it with a
  swing from before the record, which no replay knows: on l = 1 m that step holds the flight's
  largest real swing, 23.5 degrees, against 21.5-22.7 on the later steps alike).
``--params-from FILE.ulg`` (issue 29, item 2): the vehicle's own PX4 settings read from a ULog
(:mod:`swingdamp.sim.ulog_params`: velocity PID, attitude P, rate PID, hover thrust, MPC_ACC_HOR,
MPC_JERK_MAX); the replays are flown with the identification gains (without), the file's three
velocity gains alone, and all of the file's flight-control parameters the plant has, and the output
says which the plant has no counterpart for. ``--check-attitude`` adds the plant's attitude step
with the file's gains beside the real attitude response in the ULog (tilt against the tilt its
acceleration setpoint asks for: a delay + lag fit and the frequency response). With
``--params-from`` the last line's figures are those of the file's gains; targets (issue 29): corr
>= 0.9, peak within 10 %, frequency within 3 %, v NMAE <= 0.03. ``--vehicle as-flown``: the replay's
vehicle is swingdamp.sim.params.HONEYBEE_AS_FLOWN (the default Honeybee stays the plant's default). Every run
prints each single-pendulum flight's payload pull (:func:`payload_pull`).
``--lengths 1=1.045,2=2.08``: the replay's cable length per nominal length (the effective pendulum
is longer than the cable); with ``--calibrate`` and ``--params-from`` the drag and damping search
flies the file's gains and these lengths (replay options only, the plant's defaults stay).
Last line: ``worst single-pendulum sim/real: corr C, peak P %, frequency F %, v nmae V (VEHICLE vehicle)``.

Found (December 17, ``--singles --params-from log_120_no_load_velocity_steps.ulg``, 15 s lead-in):
with the file's gains l = 2 m meets every target (corr 0.91, peak -1 %, f +1.6 %, v NMAE 0.017);
l = 1 m does not: corr 0.81, peak -11 %, f +2.0 %, v NMAE 0.017 (with PX4's gyro low-pass,
IMU_GYRO_CUTOFF 30 Hz, in the profile).

Then (December 18), why:
- The "tilt lag" figures before were mis-sampled: ``plant.advance`` runs whole 2 ms ticks, so the
  step's 2.5 ms samples were 4 ms apart (its 82 ms rise is 130 ms) and the replayed ULog's 5 ms
  samples 6 ms apart (its 30 + 55 ms lag is 40 + 60 ms sampled right). For a type-1 attitude loop
  the mean delay from setpoint to tilt is 1 / MC_ROLL_P = 100 ms whatever the rate loop does
  (the rate loop, motor and filters only move how that delay is spread), which is why no plant
  parameter made it "slower"; the ULog's 40 + 85 ms fit (R^2 0.84) is a first-order fit to a
  response that is not first order: its frequency response rises to 1.13 at 2 Hz with -131 deg at
  3 Hz (underdamped), the plant's falls to 0.83 / -93 deg (overdamped); below 1 Hz, where the swing
  lives, both are 0.95-1.04 within 2 deg.
- The swing does not care: a 40 or 100 ms delay on the attitude setpoint, a 40 ms motor, 3x the
  inertia, a 5 Hz low-pass on the velocity derivative: l = 1 m corr 0.80-0.81 every one.
- What it does care about is how hard the payload pulls the vehicle: the real swing decays
  between the steps at about a third of the plant's rate (after 10 s the plant's RMS swing is 37 %
  of the real one's on both flights), and the vehicle's acceleration regressed on its lagged
  acceleration setpoint, g theta and v (:func:`payload_pull`) gives a payload pull 0.75x / 0.69x
  what m_p / 0.796 kg predicts (l = 2 m / 1 m; the plant's own replays give its ratio back within
  5 %). As a vehicle mass: 1.07 / 1.15 kg.
- swingdamp.sim.params.HONEYBEE_AS_FLOWN (1.11 kg; roll and pitch inertia x3 and a 30 ms motor, which give
  the ULog's tilt response: 1.22 / -76 deg at 2 Hz, 0.82 / -133 at 3 Hz, RMS error 0.10 against
  0.34) with the file's gains meets every target on both flights: l = 2 m corr 0.97, peak +4 %,
  f +1.6 %, v NMAE 0.015; l = 1 m 0.93, -8 %, +1.6 %, 0.016. The mass is what does it (1.11 kg
  with the default inertia and motor: 0.97 / 0.93 alike).
- ``--calibrate --vehicle as-flown`` with the file's gains: payload drag 0.005 m^2 and cable damping
  0.001 (zeta 0.0099 / 0.0095 and 0.0073 / 0.0080; cost 0.010), the scenario's 0.005 / 0 beside it
  (cost 0.038, corr and peak within a point): the payload defaults stand.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from swingdamp.fit.swing_mode import fit_swing_mode  # noqa: E402
from swingdamp.logs import read_log  # noqa: E402
from swingdamp.sim.autopilot import PositionTarget  # noqa: E402
from swingdamp.sim.params import (GRAVITY_MPS2 as GRAVITY, HONEYBEE_AS_FLOWN, PayloadKind, PayloadParams, Scenario,  # noqa: E402
                        VehicleParams)
from swingdamp.sim.plant import TICK_US  # noqa: E402
from swingdamp.sim.plant import Plant  # noqa: E402
from swingdamp.sim.scripted import enter_offboard, take_off  # noqa: E402
from swingdamp.sim.ulog_params import VELOCITY_GAINS, plant_params, read_ulog_params  # noqa: E402

DATA = Path(os.environ.get("SWINGDAMP_REAL_FLIGHTS",
                           Path(__file__).resolve().parents[2] / "shared" / "data" / "real-flights"))
NAN = math.nan
IDENTIFICATION_GAINS = (("MPC_XY_VEL_P_ACC", 1.5), ("MPC_XY_VEL_I_ACC", 0.3))
GAINS = (("identification gains", IDENTIFICATION_GAINS), ("PX4 defaults", ()))
# the replay's vehicle (--vehicle): the plant's default Honeybee, or the Honeybee as the shared
# flights show it (swingdamp.sim.params.HONEYBEE_AS_FLOWN: heavier, slower in tilt)
VEHICLES = {"default": VehicleParams(), "as-flown": HONEYBEE_AS_FLOWN}


def flights() -> list[Path]:
    return sorted(DATA.glob("*.csv"))


def payload_flights() -> list[Path]:
    """The shared flights whose payload the file name gives (the two-axis flight's does not)."""
    return [p for p in flights() if "double_pend" in p.name or re.search(r"_l-.*mp-", p.name)]


def single_pendulum(path: Path) -> bool:
    return "double_pend" not in path.name


def payload_of(path: Path, **overrides) -> PayloadParams:
    """The payload a flight's file name describes."""
    name = path.name
    if not single_pendulum(path):
        num = lambda key: float(re.search(key + r"[-_]([0-9.]+[0-9])", name).group(1))  # noqa: E731
        p = dict(kind=PayloadKind.DOUBLE, mass_kg=num("m1"), mass2_kg=num("m2"), cable_length_m=num("l1"),
                 length2_m=num("l2"))
    else:
        p = dict(mass_kg=float(re.search(r"mp-([0-9.]+[0-9])", name).group(1)),
                 cable_length_m=float(re.search(r"_l-([0-9.]+[0-9]|[0-9])", name).group(1)))
    p.update(overrides)
    return PayloadParams(**p)


@dataclass
class Replay:
    v: np.ndarray  # plant v_N (m/s)
    theta: np.ndarray  # plant theta_N (rad)
    real_v: np.ndarray
    real_theta: np.ndarray  # bias removed
    ts: float


LEAD_IN_S = 15.0  # s: the replay's ramp to the record's first velocity setpoint


def replay(path: Path, gains=IDENTIFICATION_GAINS, lead_in_s: float = 0.0, vehicle: VehicleParams | None = None,
           **payload) -> Replay:
    """The plant flying the flight's recorded velocity setpoints. The records start in flight at
    about 1 m/s: the plant reaches that first setpoint on a ``lead_in_s`` ramp (0: a step from
    hover, which swings the payload some 5 degrees more than the real one at the record's start:
    the l = 2 m flight's whole peak error with the ULog's gains) and holds it 3 s. The default 0
    keeps benchmarks/real_flights.py's figures; this script's command line ramps LEAD_IN_S.
    ``vehicle``: the plant's vehicle (default: the scenario's, the default Honeybee)."""
    log = read_log(path)
    # as the vehicle's parameters at boot (MPC_THR_HOVER seeds the hover-thrust estimate there)
    plant = Plant(Scenario(vehicle=vehicle or VehicleParams(), payload=payload_of(path, **payload),
                           px4=tuple(gains)))
    ap = plant.autopilot
    z = take_off(plant, 5.0, hover_s=3.0)
    sp_n, sp_e = np.nan_to_num(log["sp_v_n"]), np.nan_to_num(log["sp_v_e"])
    if lead_in_s > 0.0:
        enter_offboard(plant, PositionTarget(pos=(NAN, NAN, z), vel=(0.0, 0.0, NAN)))
        n_ramp, n_hold = int(round(lead_in_s / log.ts)), int(round(3.0 / log.ts))
        for k in range(n_ramp + n_hold):
            s = min(1.0, (k + 1) / n_ramp)
            ap.set_position_target(PositionTarget(pos=(NAN, NAN, z), vel=(s * sp_n[0], s * sp_e[0], NAN)))
            plant.advance(log.ts)
    else:
        enter_offboard(plant, PositionTarget(pos=(NAN, NAN, z), vel=(sp_n[0], sp_e[0], NAN)))
    v, th = np.empty(len(log)), np.empty(len(log))
    for k in range(len(log)):
        ap.set_position_target(PositionTarget(pos=(NAN, NAN, z), vel=(sp_n[k], sp_e[k], NAN)))
        plant.advance(log.ts)
        tm = plant.telemetry()
        v[k], th[k] = tm.velocity_mps[0], tm.payload_angles_rad[0]
    return Replay(v, th, log["v_n"], log["theta_n"] - np.nanmean(log["theta_n"]), log.ts)


SETTLE_S = 10.0  # s: the record's first step, flown from a swing state the replay does not know


def figures(r: Replay) -> dict:
    """The replay's figures (module docstring); ``*_late``: the same from SETTLE_S on, past the
    first step, which the real payload takes with a swing left from before the record began."""
    ok = np.isfinite(r.real_v) & np.isfinite(r.real_theta)
    th = r.theta - r.theta.mean()
    sim_mode, real_mode = fit_swing_mode(r.theta, r.v, r.ts), fit_swing_mode(r.real_theta, r.real_v, r.ts)
    peak_sim, peak_real = math.degrees(np.max(np.abs(th))), math.degrees(np.nanmax(np.abs(r.real_theta)))
    return {"v_nmae": float(np.mean(np.abs(r.v - r.real_v)[ok]) / np.ptp(r.real_v[ok])),
            "theta_nmae": float(np.mean(np.abs(th - r.real_theta)[ok]) / np.ptp(r.real_theta[ok])),
            "theta_corr": float(np.corrcoef(th[ok], r.real_theta[ok])[0, 1]),
            "peak_deg": (peak_sim, peak_real), "peak_error": peak_sim / peak_real - 1.0,
            "f_hz": (sim_mode.frequency_hz, real_mode.frequency_hz),
            "f_error": sim_mode.frequency_hz / real_mode.frequency_hz - 1.0,
            "zeta": (sim_mode.damping_ratio, real_mode.damping_ratio),
            **_late(th, r, ok)}


def _late(th: np.ndarray, r: Replay, ok: np.ndarray) -> dict:
    k = int(round(SETTLE_S / r.ts))
    late = ok.copy()
    late[:k] = False
    peak_sim, peak_real = math.degrees(np.max(np.abs(th[k:]))), math.degrees(np.nanmax(np.abs(r.real_theta[k:])))
    return {"theta_corr_late": float(np.corrcoef(th[late], r.real_theta[late])[0, 1]),
            "peak_error_late": peak_sim / peak_real - 1.0}


def line(name: str, label: str, f: dict) -> str:
    return (f"{name[:36]:36} {label:21} {f['v_nmae']:6.3f} {f['theta_nmae']:8.3f} {f['theta_corr']:+6.2f} "
            f"{f['peak_deg'][0]:5.1f}/{f['peak_deg'][1]:4.1f} ({f['peak_error']:+4.0%}) "
            f"{f['f_hz'][0]:.3f}/{f['f_hz'][1]:.3f} ({f['f_error']:+5.1%}) "
            f"{f['zeta'][0]:.3f}/{f['zeta'][1]:.3f}  {f['theta_corr_late']:+5.2f} {f['peak_error_late']:+4.0%}")


HEADER = (f"{'flight':36} {'gains':21} {'v NMAE':>6} {'th NMAE':>8} {'corr':>6} {'peak deg (err)':>17} "
          f"{'f Hz sim/real (err)':>22} {'zeta sim/real':>13}  {'from ' + format(SETTLE_S, 'g') + ' s: corr, peak'}")


def replay_lengths(text: str) -> dict[float, float]:
    """``--lengths 1=1.045,2=2.08``: the replay's cable length (m) for the flights of each
    nominal length in the file names (the effective pendulum is longer than the cable: README
    of the real flights)."""
    pairs = (item.split("=") for item in text.split(","))
    return {float(nominal): float(length) for nominal, length in pairs}


def length_over(path: Path, lengths: dict[float, float]) -> dict:
    """The payload override that sets this flight's replay cable length, if ``lengths`` has one."""
    nominal = payload_of(path).cable_length_m
    return {"cable_length_m": lengths[nominal]} if single_pendulum(path) and nominal in lengths else {}


def calibrate(paths: list[Path], gains=IDENTIFICATION_GAINS, drags=(0.0, 0.0025, 0.005, 0.0075, 0.01),
              dampings=(0.0, 0.001), lengths: dict[float, float] | None = None,
              lead_in_s: float = LEAD_IN_S, vehicle: VehicleParams | None = None) -> tuple[float, float]:
    """The payload drag area and cable damping that make the plant's swing damping ratio match
    the real flights' (least squares on the relative error of zeta over the single-pendulum
    flights, flown with ``gains``: the identification gains, or a ULog's with ``--params-from``);
    the peak and correlation are printed for each candidate. For the replay only: the result is
    printed, the plant's defaults are not changed."""
    singles = [p for p in paths if single_pendulum(p)]
    best = None
    print(f"{'drag m^2':>9} {'damping':>8}  per flight: zeta sim/real, corr, peak error")
    for drag in drags:
        for damping in dampings:
            cost, cells = 0.0, []
            for p in singles:
                f = figures(replay(p, gains, lead_in_s, vehicle, drag_area_m2=drag, cable_damping_nms=damping,
                                   **length_over(p, lengths or {})))
                cost += (f["zeta"][0] / f["zeta"][1] - 1.0) ** 2
                cells.append(f"{f['zeta'][0]:.4f}/{f['zeta'][1]:.4f} {f['theta_corr']:+.2f} {f['peak_error']:+.0%}")
            print(f"{drag:9.4f} {damping:8.4f}  " + "   ".join(cells) + f"   cost {cost:.3f}", flush=True)
            if best is None or cost < best[0]:
                best = (cost, drag, damping)
    print(f"calibrated for these gains: payload.drag_area_m2 = {best[1]:g}, payload.cable_damping_nms = {best[2]:g} "
          f"(replay option: --drag {best[1]:g} --damping {best[2]:g})")
    return best[1], best[2]


def flown_velocity_gains(path: Path) -> tuple[float, float, float, float]:
    """``(P, I, D, R^2)``: the North velocity PID a flight was flown with, read off its own
    acceleration setpoint (least squares of a_N_sp on the velocity error, its integral, minus the
    velocity's derivative low-passed at PX4's MPC_VELD_LP 5 Hz, and a constant)."""
    from scipy.signal import lfilter

    log = read_log(path)
    v, vsp, a = log["v_n"], log["sp_v_n"], log["a_n_sp"]
    ok = np.isfinite(v) & np.isfinite(vsp) & np.isfinite(a)
    e = np.where(ok, vsp - v, 0.0)
    alpha = log.ts / (log.ts + 1.0 / (2.0 * math.pi * 5.0))
    dv = lfilter([alpha], [1.0, alpha - 1.0], np.gradient(np.nan_to_num(v), log.ts))
    x = np.column_stack([e, np.cumsum(e) * log.ts, -dv, np.ones_like(e)])[ok]
    c, *_ = np.linalg.lstsq(x, a[ok], rcond=None)
    r2 = 1.0 - float(np.var(a[ok] - x @ c) / np.var(a[ok]))
    return float(c[0]), float(c[1]), float(c[2]), r2


@dataclass(frozen=True)
class PayloadPull:
    """How hard a flight's payload pulls its vehicle (:func:`payload_pull`)."""

    ratio: float  # vehicle acceleration per g * theta_N (-): the effective m_p / m_Q
    nominal: float  # m_p / m_Q with the file name's payload mass and the given vehicle mass
    delay_s: float  # the tilt lag fitted alongside: pure delay (s)
    tau_s: float  # and first-order time constant (s)
    setpoint_gain: float  # vehicle acceleration per (lagged) acceleration setpoint
    r2: float

    def vehicle_mass_kg(self, payload_kg: float) -> float:
        """The vehicle mass that makes the nominal ratio the measured one."""
        return payload_kg / self.ratio


def payload_pull(v: np.ndarray, a_sp: np.ndarray, theta: np.ndarray, ts: float,
                 nominal: float = math.nan) -> PayloadPull:
    """The payload's horizontal pull on the vehicle, read off a flight: least squares of the
    vehicle's acceleration (the derivative of v, m/s^2) on its acceleration setpoint through a delay
    and a first-order lag (grid 0-210 ms, 20-200 ms), on g * theta (the cable's pull per unit
    payload-to-vehicle mass ratio, rad: mean-removed swing angle), on v (drag) and a constant. For
    a point mass on a cable from the centre of mass the theta coefficient is m_p / m_Q (on the
    plant's replays it comes out within 5 % of it)."""
    from scipy.signal import lfilter

    ok = np.isfinite(v) & np.isfinite(a_sp) & np.isfinite(theta)
    ok[:20] = False  # the lag filter's start
    acc = np.gradient(np.nan_to_num(v), ts)
    a_sp = np.nan_to_num(a_sp)
    best = None
    for d in range(0, 8):
        u = np.concatenate([np.repeat(a_sp[:1], d), a_sp[:len(a_sp) - d]])
        for tau in (0.02, 0.04, 0.06, 0.08, 0.1, 0.12, 0.15, 0.2):
            alpha = math.exp(-ts / tau)
            x = np.column_stack([lfilter([1 - alpha], [1, -alpha], u), GRAVITY * np.nan_to_num(theta), np.nan_to_num(v),
                                 np.ones_like(v)])[ok]
            c, *_ = np.linalg.lstsq(x, acc[ok], rcond=None)
            cost = float(np.sum((acc[ok] - x @ c) ** 2))
            if best is None or cost < best[0]:
                best = (cost, d * ts, tau, c)
    cost, delay, tau, c = best
    r2 = 1.0 - cost / float(np.sum((acc[ok] - acc[ok].mean()) ** 2))
    return PayloadPull(float(c[1]), nominal, delay, tau, float(c[0]), r2)


def flight_payload_pull(path: Path, vehicle: VehicleParams | None = None) -> PayloadPull:
    """:func:`payload_pull` of a real single-pendulum flight (North axis), its nominal ratio from
    the file name's payload mass and ``vehicle``'s mass."""
    log = read_log(path)
    m_q = (vehicle or VehicleParams()).mass_kg
    return payload_pull(log["v_n"], log["a_n_sp"], log["theta_n"] - np.nanmean(log["theta_n"]), log.ts,
                        payload_of(path).mass_kg / m_q)


def print_payload_pulls(paths: list[Path]) -> None:
    """Per single-pendulum flight: the payload's measured pull on the vehicle against the default
    Honeybee's m_p / m_Q, and the vehicle mass that would make them agree."""
    print("the payload's pull on the vehicle (a_N on the lagged a_N_sp, g theta_N, v_N): measured / m_p over the "
          "default m_Q, and the vehicle mass that makes them agree")
    for p in (p for p in paths if single_pendulum(p)):
        pull = flight_payload_pull(p)
        print(f"  {p.name[:44]:44} {pull.ratio:.3f} / {pull.nominal:.3f} ({pull.ratio / pull.nominal:.2f}x): "
              f"m_Q {pull.vehicle_mass_kg(payload_of(p).mass_kg):.3f} kg  (tilt lag {pull.delay_s * 1e3:.0f} + "
              f"{pull.tau_s * 1e3:.0f} ms, setpoint gain {pull.setpoint_gain:.2f}, R^2 {pull.r2:.3f})", flush=True)


def ulog_gain_sets(path: Path) -> tuple:
    """The replay's gain sets from a ULog: without (the identification gains), the file's
    velocity gains alone, all of the file's flight-control parameters the plant takes; prints
    what is taken and what the plant has no counterpart for."""
    params = read_ulog_params(path)
    taken, left_out = plant_params(params)
    print(f"parameters from {path.name}:")
    for name, value in taken.items():
        note = " (the plant uses it in its auto modes only, not in an OFFBOARD replay)" if name == "MPC_ACC_HOR" else ""
        print(f"  {name:18} {value:<10g} -> plant's {name}{note}")
    for name, why in left_out.items():
        shown = f"{params[name]:g}" if name in params else "-"
        print(f"  {name:18} {shown:<10} no counterpart: {why}")
    velocity = tuple((n, taken[n]) for n in VELOCITY_GAINS if n in taken)
    print("the velocity PID each flight was flown with, from its own acceleration setpoint (P / I / D, R^2):")
    for flight in payload_flights():
        p, i, d, r2 = flown_velocity_gains(flight)
        print(f"  {flight.name[:44]:44} {p:.2f} / {i:.2f} / {d:.2f}  ({r2:.3f})")
    return (("identification gains", IDENTIFICATION_GAINS), ("ULog velocity gains", velocity),
            ("ULog gains", tuple(taken.items())))


ATT_DT_S = 0.005  # the ULog's vehicle_attitude period (200 Hz)


def _tilt_ne(bz_n, bz_e, bz_d):
    """The thrust direction's tilt toward North and East (rad) from the body z axis (NED)."""
    return np.arctan2(-bz_n, bz_d), np.arctan2(-bz_e, bz_d)


def _body_z(q):
    w, x, y, z = (np.asarray(c) for c in q)
    return 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)


def fit_tilt_lag(sp: np.ndarray, tilt: np.ndarray, dt: float) -> tuple[float, float, float]:
    """``(delay_s, tau_s, r2)``: the first-order lag with a pure delay that best maps the tilt
    setpoint onto the tilt (least squares, both mean-removed; rows N and E, columns time)."""
    from scipy.signal import lfilter

    sp = sp - sp.mean(axis=1, keepdims=True)
    tilt = tilt - tilt.mean(axis=1, keepdims=True)
    best = (math.inf, 0.0, 0.0)
    for d in range(0, 21):
        u = np.concatenate([np.repeat(sp[:, :1], d, axis=1), sp[:, :sp.shape[1] - d]], axis=1)
        for tau in np.arange(0.005, 0.4, 0.005):
            a = math.exp(-dt / tau)
            y = lfilter([1 - a], [1, -a], u, axis=1, zi=u[:, :1] * a)[0]
            cost = float(np.sum((y - tilt) ** 2))
            if cost < best[0]:
                best = (cost, d * dt, tau)
    return best[1], best[2], 1.0 - best[0] / float(np.sum(tilt ** 2))


def _attitude_step(gains: tuple, step_rad: float = 0.2, vehicle: VehicleParams | None = None) -> tuple[float, float]:
    """``(rise_s, overshoot)``: 10-90 % rise time and overshoot of the plant's true pitch on an
    offboard attitude step of ``step_rad`` from hover (no payload), sampled every rate-loop tick
    (2 ms; the plant advances in whole ticks, so a 2.5 ms sample period would really be 4 ms)."""
    from swingdamp.sim.autopilot import AttitudeTarget
    from swingdamp.sim.cascade import quat_from_euler, quat_to_euler

    plant = Plant(Scenario(vehicle=vehicle or VehicleParams(), payload=PayloadParams(kind=PayloadKind.NONE),
                           px4=tuple(gains)))
    ap = plant.autopilot
    z = take_off(plant, 5.0, hover_s=2.0)
    hold = PositionTarget(pos=(NAN, NAN, z), vel=(0.0, 0.0, NAN))
    enter_offboard(plant, hold)
    for _ in range(50):  # 1 s of hover in OFFBOARD, the setpoint streamed (no offboard loss)
        ap.set_position_target(hold)
        plant.advance(0.02)
    thrust = ap.thrust_sp / math.cos(step_rad)
    q_step = quat_from_euler(0.0, step_rad, quat_to_euler(plant.truth().attitude_q)[2])
    dt_s = TICK_US * 1e-6
    pitch = []
    for _ in range(int(round(1.0 / dt_s))):
        ap.set_attitude_target(AttitudeTarget(q_step, (0.0, 0.0, 0.0), thrust))
        plant.step()
        pitch.append(quat_to_euler(plant.truth().attitude_q)[1])
    p = np.asarray(pitch)
    t10, t90 = np.argmax(p >= 0.1 * step_rad), np.argmax(p >= 0.9 * step_rad)
    return float((t90 - t10) * dt_s), float(p.max() / step_rad - 1.0)


TILT_FREQS_HZ = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)


def tilt_frequency_response(sp: np.ndarray, tilt: np.ndarray, dt: float,
                            freqs=TILT_FREQS_HZ) -> np.ndarray:
    """The tilt's frequency response to its setpoint (complex, per frequency of ``freqs``, Hz):
    cross-spectrum over the setpoint's spectrum (Welch, 8 s segments), N and E averaged (rows N
    and E, columns time, every ``dt`` s)."""
    from scipy.signal import csd, welch

    h = []
    for ax in range(2):
        x, y = sp[ax] - sp[ax].mean(), tilt[ax] - tilt[ax].mean()
        f, pxy = csd(x, y, fs=1.0 / dt, nperseg=int(round(8.0 / dt)))
        _, pxx = welch(x, fs=1.0 / dt, nperseg=int(round(8.0 / dt)))
        h.append(pxy / pxx)
    hm = (h[0] + h[1]) / 2.0
    return np.array([hm[np.argmin(np.abs(f - f0))] for f0 in freqs])


PLANT_DT_S = 0.01  # the plant's attitude sampled every 5 rate-loop ticks, twice per 50 Hz setpoint


def check_attitude(ulog: Path, gains: dict) -> None:
    """The plant's attitude loop with the file's gains against the real one: the tilt against the
    tilt its thrust setpoint asks for, fitted as a delay and a first-order lag and as a frequency
    response (|H| and phase), on the ULog's own flight and on the plant (no payload) flying the
    ULog's velocity setpoints, with the default vehicle and the as-flown one; and the plant's
    10-90 % rise time and overshoot on a 0.2 rad attitude step."""
    from pyulog import ULog

    u = ULog(str(ulog), ["vehicle_attitude", "vehicle_local_position_setpoint"])
    att = u.get_dataset("vehicle_attitude").data
    sp = u.get_dataset("vehicle_local_position_setpoint").data
    ok = np.isfinite(sp["vx"]) & np.isfinite(sp["thrust[0]"])
    t_sp = sp["timestamp"][ok]
    t_att = att["timestamp"][(att["timestamp"] >= t_sp[0]) & (att["timestamp"] <= t_sp[-1])]
    k = np.clip(np.searchsorted(t_sp, t_att, side="right") - 1, 0, len(t_sp) - 1)
    thr = [sp[f"thrust[{i}]"][ok][k] for i in range(3)]
    real_sp = np.array(_tilt_ne(-thr[0], -thr[1], -thr[2]))
    ia = np.isin(att["timestamp"], t_att)
    real = np.array(_tilt_ne(*_body_z([att[f"q[{i}]"][ia] for i in range(4)])))
    # in flight only: the log ends on the ground with the vehicle tipped over (tilt > 2 rad)
    over = np.flatnonzero(np.max(np.abs(real), axis=0) > 0.6)
    end = (over[0] - int(1.0 / ATT_DT_S)) if len(over) else real.shape[1]
    real_sp, real = real_sp[:, :end], real[:, :end]
    h_real = tilt_frequency_response(real_sp, real, ATT_DT_S)
    rows = [("real (ULog)", fit_tilt_lag(real_sp, real, ATT_DT_S), h_real, None)]
    # the plant, no payload, flying the ULog's velocity setpoints at 50 Hz
    vx, vy = sp["vx"][ok], sp["vy"][ok]
    n_sub = int(round(0.02 / PLANT_DT_S))
    for label, g, vehicle in (("plant, ULog gains", tuple(gains.items()), VehicleParams()),
                              ("as-flown, ULog gains", tuple(gains.items()), HONEYBEE_AS_FLOWN),
                              ("plant, default gains", (), VehicleParams())):
        plant = Plant(Scenario(vehicle=vehicle, payload=PayloadParams(kind=PayloadKind.NONE), px4=g))
        ap = plant.autopilot
        z = take_off(plant, 5.0, hover_s=2.0)
        enter_offboard(plant, PositionTarget(pos=(NAN, NAN, z), vel=(vx[0], vy[0], NAN)))
        q, q_sp = [], []
        for j in range(len(vx)):
            ap.set_position_target(PositionTarget(pos=(NAN, NAN, z), vel=(vx[j], vy[j], NAN)))
            for _ in range(n_sub):
                plant.advance(PLANT_DT_S)
                tm = plant.telemetry()
                q.append(tm.attitude_q)
                q_sp.append(tm.attitude_sp_q)
        tilt_sp, tilt = np.array(_tilt_ne(*_body_z(np.array(q_sp).T))), np.array(_tilt_ne(*_body_z(np.array(q).T)))
        rows.append((label, fit_tilt_lag(tilt_sp, tilt, PLANT_DT_S), tilt_frequency_response(tilt_sp, tilt, PLANT_DT_S),
                     _attitude_step(g, vehicle=vehicle)))
    print("attitude loop: tilt against its setpoint, fitted delay + first-order lag (N and E together), its frequency "
          "response |H| / phase deg, and the RMS of H minus the ULog's over those frequencies")
    print(f"  {'':22} {'delay ms':>8} {'tau ms':>7} {'R^2':>6} "
          + " ".join(f"{format(f, 'g') + ' Hz':>12}" for f in TILT_FREQS_HZ)
          + f" {'vs ULog':>7} {'0.2 rad step: 10-90 % ms, overshoot':>36}")
    for label, (delay, tau, r2), h, step_fig in rows:
        step = f"{step_fig[0] * 1e3:28.0f} {step_fig[1]:+7.1%}" if step_fig else f"{'-':>36}"
        resp = " ".join(f"{abs(x):5.2f}/{math.degrees(np.angle(x)):+5.0f}" + " " for x in h)
        err = float(np.sqrt(np.mean(np.abs(h - h_real) ** 2)))
        print(f"  {label:22} {delay * 1e3:8.0f} {tau * 1e3:7.0f} {r2:6.3f} {resp}{err:7.3f} {step}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calibrate", action="store_true", help="search the payload drag and cable damping")
    ap.add_argument("--drag", type=float, help="payload.drag_area_m2 for the replays (default: the scenario's)")
    ap.add_argument("--damping", type=float, help="payload.cable_damping_nms for the replays")
    ap.add_argument("--params-from", type=Path, metavar="FILE.ulg",
                    help="replay with the vehicle's PX4 gains read from this ULog's parameters")
    ap.add_argument("--check-attitude", action="store_true",
                    help="with --params-from: the plant's attitude step against the ULog's attitude response")
    ap.add_argument("--singles", action="store_true", help="only the single-pendulum flights")
    ap.add_argument("--lead-in", type=float, default=LEAD_IN_S, metavar="S",
                    help=f"ramp to the record's first setpoint over S s (default {LEAD_IN_S:g}; 0: step from hover)")
    ap.add_argument("--lengths", type=replay_lengths, default={}, metavar="L=LEN,...",
                    help="replay cable length per nominal length, e.g. 1=1.045,2=2.08 (m)")
    ap.add_argument("--vehicle", choices=tuple(VEHICLES), default="default",
                    help="the replay's vehicle: the plant's default Honeybee, or as the shared flights show it "
                         "(swingdamp.sim.params.HONEYBEE_AS_FLOWN)")
    ap.add_argument("--drags", type=lambda t: tuple(float(x) for x in t.split(",")),
                    help="--calibrate's drag areas (m^2, comma-separated)")
    ap.add_argument("--dampings", type=lambda t: tuple(float(x) for x in t.split(",")),
                    help="--calibrate's cable dampings (N m s/rad, comma-separated)")
    args = ap.parse_args()
    grid = {k: v for k, v in (("drags", args.drags), ("dampings", args.dampings)) if v is not None}
    paths = payload_flights()
    if args.singles:
        paths = [p for p in paths if single_pendulum(p)]
    gain_sets = GAINS
    if args.params_from is not None:
        gain_sets = ulog_gain_sets(args.params_from)
        if args.check_attitude:
            check_attitude(args.params_from, dict(gain_sets[-1][1]))
    if not paths:
        sys.exit(f"sim_to_real: no real flights in {DATA} (they come from the thesis author's public flight "
                 f"logs, not shipped; set SWINGDAMP_REAL_FLIGHTS)")
    vehicle = VEHICLES[args.vehicle]
    if args.calibrate:
        calibrate(paths, gain_sets[-1][1] if args.params_from else IDENTIFICATION_GAINS, lengths=args.lengths,
                  lead_in_s=args.lead_in, vehicle=vehicle, **grid)
        return
    print_payload_pulls(paths)
    over = {k: v for k, v in (("drag_area_m2", args.drag), ("cable_damping_nms", args.damping)) if v is not None}
    print(f"vehicle: {args.vehicle} ({vehicle})")
    print(HEADER)
    worst = {"corr": 1.0, "peak": 0.0, "f": 0.0, "v": 0.0}
    for path in paths:
        for label, gains in gain_sets:
            f = figures(replay(path, gains, args.lead_in, vehicle, **over, **length_over(path, args.lengths)))
            print(line(path.name, label, f), flush=True)
            if label == gain_sets[-1 if args.params_from else 0][0] and single_pendulum(path):
                worst = {"corr": min(worst["corr"], f["theta_corr"]), "peak": max(worst["peak"], abs(f["peak_error"])),
                         "f": max(worst["f"], abs(f["f_error"])), "v": max(worst["v"], f["v_nmae"])}
    print(f"worst single-pendulum sim/real: corr {worst['corr']:.2f}, peak {worst['peak']:.0%}, "
          f"frequency {worst['f']:.1%}, v nmae {worst['v']:.3f} ({args.vehicle} vehicle)")


if __name__ == "__main__":
    main()
