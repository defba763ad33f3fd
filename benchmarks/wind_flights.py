"""Identification flights of the plant in calm air and in S3 with gusts (issue 29, item 4's test
bed), flown in lockstep and cached on disk.

S3 is DESIGN.md's wind scenario (l = 2 m, m_p = 0.3 kg, seed 3, a 2 m/s North wind step at
t = 19 s); "S3 with G m/s gusts" adds the plant's Gauss-Markov turbulence (src/swingdamp/sim/wind.py) with an RMS
of G m/s on each axis (correlation length 50 m: a time constant of 50 s before the step, 25 s
after it). The calm flight is the same scenario and seed without any wind. Each flight is the
identification stage of tests/id_flights.py's plan (its softer velocity gains, generated steps of
1.5 m/s); ``count`` steps keep it short.

The rows (:func:`print_wind_rows`) check the argument that the 1.5x target is out of reach of
any fit (the wind changes inside the MPC's 5 s horizon): each fit is also judged told how the
disturbance went on inside the horizon, and on the model alone (the gusty fit on calm data).
Found (December 18): told the disturbance, the calm fit's horizon NMAE on the gusty flight falls
from 0.137 to 0.045 (DMDc; HAVOK 0.134 to 0.042): two thirds of it is the wind changing inside the
horizon, as argued. The rest is not a fit's either: told the disturbance the gusts/calm ratio is
still 4.2-6.6 for every fit (calm 0.007-0.009, gusts 0.034-0.060), the gusty fits no better on the
gusty data than the calm fit (0.039 against 0.044): the gusts also push the payload and change the
quadratic drag, which the MPC's disturbance model (an input offset on v, a bias on theta) cannot
carry. Judged on the model (the gusty fit on the calm flight over the calm fit): best 1.93x (DMDc,
disturbance-aware), not within 1.5x either.

The cache (``$SWINGDAMP_WIND_FLIGHTS`` or ``~/.cache/swingdamp/wind-flights``) is keyed by the
scenario, the plan and the plant's and companion's sources (a changed plant flies again).
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.logs import FlightLog, read_log  # noqa: E402
from swingdamp.sim.params import PayloadParams, Scenario, WindParams, WindStep  # noqa: E402

GUST_RMS_MPS = 4.0  # issue 29, item 4: S3 with 4 m/s gusts
COUNT = 24  # identification steps per flight (the tests' flights have 30)
SEED = 2021  # the steps' seed (the plan's); the scenario's seed is S3's


def s3(gust_rms_mps: float) -> Scenario:
    """S3 (0 m/s: calm, no wind step either) with turbulence of ``gust_rms_mps`` RMS per axis."""
    wind = WindParams() if gust_rms_mps == 0.0 else WindParams(
        steps=(WindStep(t_s=19.0, velocity_mps=(2.0, 0.0, 0.0)),), turbulence_mps=gust_rms_mps)
    return Scenario(name="S3" if gust_rms_mps else "S3-calm", seed=3,
                    payload=PayloadParams(mass_kg=0.3, cable_length_m=2.0), wind=wind)


def cache_dir() -> Path:
    return Path(os.environ.get("SWINGDAMP_WIND_FLIGHTS", Path.home() / ".cache" / "swingdamp" / "wind-flights"))


def _sources_digest() -> str:
    h = hashlib.sha256()
    for folder in ("src/swingdamp",):  # the plant and the companion
        for path in sorted((ROOT / folder).rglob("*.py")):
            h.update(path.relative_to(ROOT).as_posix().encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def flight(gust_rms_mps: float, count: int = COUNT, seed: int = SEED) -> FlightLog:
    """The identification log of S3 with ``gust_rms_mps`` gusts (0: calm), flown once and cached."""
    sys.path.insert(0, str(ROOT / "tests"))
    from id_flights import id_plan

    scenario, plan = s3(gust_rms_mps), id_plan(seed, count)
    key = hashlib.sha256(repr((scenario, plan, _sources_digest())).encode()).hexdigest()[:16]
    out = cache_dir() / f"s3-g{gust_rms_mps:g}-n{count}-s{seed}-{key}"
    done = out / "log-path"  # written last: a flight cut short flies again
    if not done.is_file():
        from swingdamp.sim.lockstep import run_lockstep

        result = run_lockstep(plan, scenario, out / "run")
        if result.status.value != "ok":
            raise RuntimeError(f"the identification flight of {scenario.name} failed: {result.status_text}")
        done.write_text(str(Path(result.log).resolve().relative_to(out.resolve())))
    return read_log(out / done.read_text().strip())


WIND_RATIO_TARGET = 1.5  # issue 29, item 4: horizon NMAE in S3's gusts within 1.5x of calm
METHODS = ("dmdc", "havok", "greybox")


def wind_figures(gust_rms_mps: float = GUST_RMS_MPS, methods=METHODS) -> list[dict]:
    """Per method and fit (today's, disturbance-aware): the held-out horizon NMAE (the MPC's own
    Kalman estimate predicted over its horizon, :func:`swingdamp.fit.metrics.horizon_nmae`) of
    the fit to the calm flight and of the fit to the gusty one, each on its own flight's last
    40 %, and the gusty fit's on the calm flight's last 40 % (the model alone, without the gusts
    no model predicts). Beside each horizon NMAE the same told how the disturbance went on
    (``*_known``: :func:`swingdamp.fit.metrics.horizon_nmae_known_disturbance`, a diagnostic no
    MPC can have), and the calm fit on the gusty flight, both ways."""
    from swingdamp.fit.metrics import horizon_nmae, horizon_nmae_known_disturbance
    from swingdamp.fit.pipeline import fit_logs
    from swingdamp.fit.signals import prepare

    logs = {"calm": flight(0.0), "gust": flight(gust_rms_mps)}
    data = {k: prepare([log], "N") for k, log in logs.items()}
    rows = []
    for method in methods:
        for disturbance in (False, True):
            row = {"method": method, "fit": "disturbance-aware" if disturbance else "today's"}
            for k, log in logs.items():
                model, s = fit_logs([log], method, disturbance=disturbance)
                row[k] = horizon_nmae(model, data[k].test, data[k].y_range)[0]
                row[f"{k}_known"] = horizon_nmae_known_disturbance(model, data[k].test, data[k].y_range)[0]
                row[f"{k}_60_40"] = s.nmae
                row[f"{k}_qp"] = (s.q, s.p)
                if k == "calm":
                    row["calm_on_gust"] = horizon_nmae(model, data["gust"].test, data["gust"].y_range)[0]
                    row["calm_on_gust_known"] = horizon_nmae_known_disturbance(
                        model, data["gust"].test, data["gust"].y_range)[0]
                if k == "gust":
                    row["gust_on_calm"] = horizon_nmae(model, data["calm"].test, data["calm"].y_range)[0]
            row["ratio"] = row["gust"] / row["calm"]
            row["ratio_known"] = row["gust_known"] / row["calm_known"]
            rows.append(row)
    return rows


def print_wind_rows(rows: list[dict], gust_rms_mps: float = GUST_RMS_MPS) -> None:
    print(f"wind: S3 (l = 2 m, 0.3 kg) calm against {gust_rms_mps:g} m/s RMS gusts, horizon NMAE on each flight's "
          f"held-out 40 % (60/40 NMAE beside it); the gusty fit on the calm flight too")
    for r in rows:
        qp = lambda k: "" if r[f"{k}_qp"][0] is None else f" {r[f'{k}_qp']}"  # noqa: E731
        print(f"wind {r['method']:8} {r['fit']:17}: calm {r['calm']:.4f} ({r['calm_60_40']:.4f}){qp('calm')}, gusts "
              f"{r['gust']:.4f} ({r['gust_60_40']:.4f}){qp('gust')}, ratio {r['ratio']:.2f} (target <= "
              f"{WIND_RATIO_TARGET}); the gusty fit on the calm flight {r['gust_on_calm']:.4f} "
              f"({r['gust_on_calm'] / r['calm']:.2f}x)", flush=True)
        print(f"wind {r['method']:8} {r['fit']:17}: told the disturbance: calm {r['calm_known']:.4f}, gusts "
              f"{r['gust_known']:.4f}, ratio {r['ratio_known']:.2f}; the calm fit on the gusty flight "
              f"{r['calm_on_gust']:.4f} (told the disturbance {r['calm_on_gust_known']:.4f})", flush=True)
    model = min(rows, key=lambda r: r["gust_on_calm"] / r["calm"])
    print(f"wind judged on the model (the gusty fit on the calm flight over the calm fit there): best "
          f"{model['gust_on_calm'] / model['calm']:.2f} ({model['method']}, {model['fit']}); "
          f"target <= {WIND_RATIO_TARGET}")
    known = min(rows, key=lambda r: r["ratio_known"])
    print(f"wind told the disturbance (the filter's later estimates inside the horizon): ratio gusts/calm best "
          f"{known['ratio_known']:.2f} ({known['method']}, {known['fit']})")
    best = min(rows, key=lambda r: r["ratio"])
    today = min(r["ratio"] for r in rows if r["fit"] == "today's")
    print(f"wind horizon nmae ratio gusts/calm: best {best['ratio']:.2f} ({best['method']}, {best['fit']}), "
          f"today's best {today:.2f}; target <= {WIND_RATIO_TARGET}")


if __name__ == "__main__":
    print_wind_rows(wind_figures())
