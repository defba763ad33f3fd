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

import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.ident.model import ModelKind  # noqa: E402
from companion.ident.pipeline import fit_logs  # noqa: E402
from companion.logs import read_log  # noqa: E402
from companion.mission import run_lockstep  # noqa: E402
from companion.plans import plan_from_mapping  # noqa: E402
from sim.params import PayloadKind, PayloadParams, Scenario  # noqa: E402
from tests.id_flights import id_flight  # noqa: E402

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
        r = run_lockstep(plan("estimated", ["LQR"]), bare, tmp / "none", models=models_default, report=False)
        log = read_log(r.damping[0].log)
        rms = float(np.degrees(np.sqrt(np.nanmean(log["theta_n"] ** 2 + log["theta_e"] ** 2))))
        print(f"no payload ({r.status_text}): estimated swing RMS {rms:.2f} deg (target <= 0.5)", flush=True)
    print(f"sensorless/sensor settling ratio: {worst:.2f}")


if __name__ == "__main__":
    main()
