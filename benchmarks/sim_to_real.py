"""Sim-to-real (DESIGN.md section 8): replay a real flight's velocity-setpoint sequence through the
plant with the same payload and compare the velocity and swing with the recorded ones.

The plant flies the recorded North/East velocity setpoints (vel_sp.x/.y of the real-flight CSV)
as OFFBOARD velocity setpoints under its PX4-like PID, for the velocity gains given here (the
real flights' gains are not in the logs; the PX4 defaults and the softer identification gains
are both shown). Figures: MAE of v_N and theta_N over the flight, normalised by the recorded
range (the NMAE's normalisation), and the correlation of the swing angles.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from companion.logs import read_log  # noqa: E402
from sim.autopilot import PositionTarget  # noqa: E402
from sim.params import PayloadParams, Scenario  # noqa: E402
from sim.plant import Plant  # noqa: E402
from sim.scripted import enter_offboard, take_off  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-flights"
NAN = math.nan


def replay(path: Path, gains) -> dict:
    log = read_log(path)
    mp = float(re.search(r"mp-([0-9.]+)", path.name).group(1))
    length = float(re.search(r"_l-([0-9.]+)", path.name).group(1))
    plant = Plant(Scenario(payload=PayloadParams(mass_kg=mp, cable_length_m=length)))
    ap = plant.autopilot
    for name, value in gains:
        ap.set_param(name, value)
    z = take_off(plant, 5.0, hover_s=3.0)
    sp_n = np.nan_to_num(log["sp_v_n"])
    sp_e = np.nan_to_num(log["sp_v_e"])
    enter_offboard(plant, PositionTarget(pos=(NAN, NAN, z), vel=(sp_n[0], sp_e[0], NAN)))
    v, th = [], []
    for k in range(len(log)):
        ap.set_position_target(PositionTarget(pos=(NAN, NAN, z), vel=(sp_n[k], sp_e[k], NAN)))
        plant.advance(log.ts)
        tm = plant.telemetry()
        v.append(tm.velocity_mps[0])
        th.append(tm.payload_angles_rad[0])
    v, th = np.array(v), np.array(th)
    rv, rth = log["v_n"], log["theta_n"] - np.nanmean(log["theta_n"])  # the sensor's bias removed
    ok = np.isfinite(rv) & np.isfinite(rth)
    return {"v_nmae": float(np.mean(np.abs(v - rv)[ok]) / np.ptp(rv[ok])),
            "theta_nmae": float(np.mean(np.abs(th - th.mean() - rth)[ok]) / np.ptp(rth[ok])),
            "theta_corr": float(np.corrcoef(th[ok], rth[ok])[0, 1]),
            "peak_theta_deg": (math.degrees(np.max(np.abs(th))), math.degrees(np.nanmax(np.abs(rth))))}


def main() -> None:
    for path in sorted(DATA.glob("*_l-*mp-*.csv")):
        for label, gains in (("PX4 defaults", ()), ("P 1.5 I 0.3", (("MPC_XY_VEL_P_ACC", 1.5),
                                                                      ("MPC_XY_VEL_I_ACC", 0.3)))):
            r = replay(path, gains)
            print(f"{path.name[:34]:34} {label:13} v NMAE {r['v_nmae']:.3f}  theta NMAE {r['theta_nmae']:.3f}  "
                  f"theta corr {r['theta_corr']:+.2f}  peak theta sim/real {r['peak_theta_deg'][0]:.1f}/"
                  f"{r['peak_theta_deg'][1]:.1f} deg", flush=True)


if __name__ == "__main__":
    main()
