"""Damping without a payload-angle sensor (issue 16): the swing estimated from the IMU.

In lockstep with sensor noise on (accelerometer noise, vibration and bias at the scenario's
defaults), for the default payload (0.2 kg on 1 m) and S1 (0.3 kg on 2 m): the models come
from an identification flight with the sensor; then the same LQR and MPC damping flights
twice, on the sensor's angles and on the estimate (``estimated+debug_vect:PAYLOAD``: the sensor
only logged beside it). Prints the estimate's RMS error against the sensor over the damping
flights, the swing settling (periods, first step) of both, and the estimated swing on a vehicle
without a payload (flown with the default payload's models). Last line:
``sensorless/sensor settling ratio: X`` (the worse of LQR and MPC over the payloads).
"""

from __future__ import annotations

import copy
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.fit.model import ModelKind  # noqa: E402
from swingdamp.fit.pipeline import fit_logs  # noqa: E402
from swingdamp.logs import read_log  # noqa: E402
from swingdamp.sim.lockstep import run_lockstep  # noqa: E402
from swingdamp.plan.flight_plan import plan_from_mapping  # noqa: E402
from swingdamp.logs import FlightLog  # noqa: E402
from swingdamp.sim.params import PayloadKind, PayloadParams, Scenario, VehicleParams  # noqa: E402
from tests.id_flights import id_flight  # noqa: E402

GRID = [(mp, l) for mp in (0.1, 0.2, 0.3) for l in (0.5, 1.0, 2.0)]

CONTROLLERS = ("LQR", "MPC")
PAYLOADS = {"default (0.2 kg, 1 m)": (0.2, 1.0, 4), "S1 (0.3 kg, 2 m)": (0.3, 2.0, 1)}


def plan(angles: str, controllers=CONTROLLERS):
    return plan_from_mapping({"name": "sensorless", "flight": {"payload_angles": angles},
                              "damping": {"controllers": list(controllers), "steps": [[1.0, 20.0], [-1.0, 20.0]],
                                          "settle_s": 5.0}})


def estimate_error_deg(log) -> float:
    """RMS of the estimate against the sensor over the flight (both axes), deg."""
    e = np.column_stack([log["theta_n"] - log["sensor_theta_n"], log["theta_e"] - log["sensor_theta_e"]])
    return float(np.degrees(np.sqrt(np.nanmean(e ** 2))))


def blind(log: FlightLog) -> FlightLog:
    """The log as a vehicle without a swing sensor records it."""
    data = dict(log.data)
    data["theta_n"] = np.full(len(log), np.nan)
    data["theta_e"] = np.full(len(log), np.nan)
    return FlightLog(data, dict(log.meta))


def identification_grid() -> tuple[float, float]:
    """Prints the sensorless fit per grid point; returns the worst |error| of l and of m_p."""
    mq = VehicleParams().mass_kg
    worst_l = worst_m = 0.0
    print("sensorless identification (grey box on the accelerometer; no angles in the log):")
    for mp, l in GRID:
        _, g = fit_logs([blind(id_flight(mp, l))], "greybox")
        imu = g.sensorless[0]
        el, em, er = g.cable_length / l - 1, g.payload_mass / mp - 1, imu["mass_ratio"] / (mp / mq) - 1
        worst_l, worst_m = max(worst_l, abs(el)), max(worst_m, abs(em))
        print(f"  {mp:.1f} kg on {l:.1f} m: cable {g.cable_length:.3f} m ({el:+.1%}), payload {g.payload_mass:.3f} kg "
              f"({em:+.1%}), m_p/m_Q from the IMU {imu['mass_ratio']:.3f} ({er:+.1%})", flush=True)
    print(f"  worst: cable {worst_l:.1%} (target 5%), payload mass {worst_m:.1%} (target 10%)", flush=True)
    return worst_l, worst_m


def main() -> None:
    worst = 0.0
    models_default = None
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for label, (mp, l, seed) in PAYLOADS.items():
            log = id_flight(mp, l)
            models = {ModelKind.PHYSICAL: fit_logs([log], "greybox")[0],
                      ModelKind.DELAY: fit_logs([log], "dmdc", stabilise=True)[0]}
            models_default = models_default or models
            sc = Scenario(payload=PayloadParams(mass_kg=mp, cable_length_m=l), seed=seed)
            sensor = run_lockstep(plan("debug_vect:PAYLOAD"), sc, tmp / f"{mp}-sensor", models=models, report=False)
            est = run_lockstep(plan("estimated+debug_vect:PAYLOAD"), sc, tmp / f"{mp}-est", models=models,
                               report=False)
            print(f"{label}: sensor {sensor.status_text}, estimated {est.status_text}", flush=True)
            for name in CONTROLLERS:
                a = sensor.controllers[name]["swing_periods"]
                b = est.controllers[name]["swing_periods"]
                err = estimate_error_deg(read_log(next(r.log for r in est.damping if r.name == name)))
                ratio = b / a if a else math.inf
                worst = max(worst, ratio)
                print(f"  {name}: swing settled in {a:.2f} periods on the sensor, {b:.2f} on the estimate "
                      f"(ratio {ratio:.2f}); estimate RMS error {err:.2f} deg", flush=True)
        bare = Scenario(payload=PayloadParams(kind=PayloadKind.NONE), seed=5)
        no_thrust = {k: copy.deepcopy(m) for k, m in models_default.items()}
        no_thrust[ModelKind.PHYSICAL].params.pop("hover_thrust", None)
        for label, ms in (("", models_default), (", the angle's evidence alone (no hover thrust)", no_thrust)):
            r = run_lockstep(plan("estimated", ["LQR"]), bare, tmp / f"none{len(label)}", models=ms, report=False)
            log = read_log(r.damping[0].log)
            rms = float(np.degrees(np.sqrt(np.nanmean(log["theta_n"] ** 2 + log["theta_e"] ** 2))))
            p = float(np.nanmedian(log["payload_probability"]))
            print(f"no payload{label} ({r.status_text}): estimated swing RMS {rms:.3f} deg (target <= 0.5), "
                  f"median payload probability {p:.3g}", flush=True)
    identification_grid()
    print(f"sensorless/sensor settling ratio: {worst:.2f}")


if __name__ == "__main__":
    main()
