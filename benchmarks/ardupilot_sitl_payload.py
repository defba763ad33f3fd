"""Issue 30, item 4: the quick id-then-damp mission against ArduPilot Copter SITL's own slung
payload (libraries/SITL/SIM_SlungPayload.cpp: a physics model none of us wrote), the companion
speaking ArduPilot's dialect (GUIDED, our altitude loop) and taking the swing from the payload's
own GLOBAL_POSITION_INT (``position:2``, 10 Hz), as docs/ardupilot-sitl.md describes.

SITL runs in a network namespace of its own (``unshare -n``: its TCP ports bind every
interface), the companion connects to SERIAL0 (TCP 5760) through a small relay of ours that
answers SITL's TERRAIN_REQUESTs with flat ground (without terrain data the payload never falls,
docs/ardupilot-sitl.md fact 10). Skips (says why, exit 0) without the build at
``/work/ardupilot/build/sitl/bin/arducopter`` (``ARDUPILOT_SITL`` overrides) or without the
permission to make a namespace.

    python benchmarks/ardupilot_sitl_payload.py                    # 2 m, 0.5 kg (SIM_SLUP_LINELEN, _WEIGHT)
    python benchmarks/ardupilot_sitl_payload.py --grid             # 1 m and 2 m x 0.3 kg and 0.5 kg
    python benchmarks/ardupilot_sitl_payload.py --grid --plant     # each also on our plant like SITL's vehicle
    python benchmarks/ardupilot_sitl_payload.py --grid --plant-only  # our plant alone (no SITL needed)
    python benchmarks/ardupilot_sitl_payload.py --script           # also ArduPilot's own copter-slung-payload.lua
    python benchmarks/ardupilot_sitl_payload.py --script-only --script-off  # the script, and the flight without it

Prints per payload the mission's status, the fitted line length against SIM_SLUP_LINELEN and each
controller's swing settling in periods per step, as the companion measured it and on the true
swing (SITL's own dataflash log, the SLUP message: the payload's offset from the simulated
vehicle, the simulator's state and not the EKF's, as issue 30 asks), with the companion's swing
against the true one (rms and mean error, deg). The companion's swing is the payload's true
position against the vehicle's EKF position, whose error (measured on SITL: -1 cm and 26 ms of
lag, i.e. 1.0 deg + 2.1 deg per m/s on a 1 m line) it takes for swing. Last line
``ardupilot sitl swing periods LQR/MPC: X/Y``: the true swing's settling, the means over the
steps and payloads flown (the companion's own figure on the line before it).
``--keep-sitl`` keeps SITL's working directory (its dataflash logs) for a look afterwards.
``--payload-offset S`` is the plan's ``flight.payload_position_offset_s`` (default 0.026, the
EKF's lag measured on SITL's logs; 0 flies without it); per controller the benchmark also
prints the offset still in the companion's swing, the least-squares d of err = c + d v / l
against SITL's truth (docs/ardupilot-sitl.md fact 15).

Session 11 (2026-12-17, SITL f04add8b1b0e at --speedup 1, quad 3.0 kg, DRAG 1, graded on the
companion's own swing, designs without the attitude shaping's lag) missed the 2 periods on the
MPC's return steps (3.1-3.2 on 2 m) and on the 1 m line (LQR 4.7-5.0 on the return step); one
1 m flight failed on a 2 s silence of SITL (a starved host; the watchdog is 5 s now, below).
Both causes are in docs/ardupilot-sitl.md (facts 12-14).

``--grid`` 2026-12-18 (session 16; 4 min a payload, step 1 out at 1 m/s, step 2 back to hover;
periods per step on the true swing, the companion's own figure in brackets), every flight ok:

    0.3 kg / 1 m  l 0.992 m (-0.8 %)  LQR 0.91/0.95 (0.90/4.41)  MPC 1.39/1.47 (1.40/3.15)
    0.5 kg / 1 m  l 0.995 m (-0.5 %)  LQR 0.94/0.96 (0.99/0.99)  MPC 1.33/1.59 (2.62/5.36)
    0.3 kg / 2 m  l 1.997 m (-0.1 %)  LQR 0.82/0.88 (0.80/0.91)  MPC 1.11/1.22 (1.11/2.96)
    0.5 kg / 2 m  l 1.993 m (-0.3 %)  LQR 0.85/0.88 (0.81/0.95)  MPC 1.20/1.26 (1.19/2.96)

companion's swing against the true one: rms 1.9-2.1 deg on 1 m, 0.8-0.9 deg on 2 m (mean error
+1.4 to +1.8 and +0.7 to +0.8 deg: the EKF's lag); last line
``ardupilot sitl swing periods LQR/MPC: 0.90/1.32`` (own swing 1.34/2.60). On 1 m / 0.5 kg the
design's lag alone (same session, true swing) took the LQR from 1.33/1.36 to 0.94/0.96 periods
and the MPC from 1.46/1.48 to 1.44/1.46.

The default payload with ``--plant`` (2 m, 0.5 kg, same day): status ok, l 1.993 m (-0.4 %),
true swing LQR 0.85/0.88, MPC 1.19/1.26 (own swing 0.81/0.92, 1.16/3.26); our plant like SITL's
vehicle LQR 0.81/0.84, MPC 1.01/1.13 (SITL over plant 1.05 and 1.14); last line
``ardupilot sitl swing periods LQR/MPC: 0.86/1.22``.

Session 17 (2026-12-18, default payload 2 m / 0.5 kg, the position offset of fact 15), one run
each, every flight ok, l 1.991-1.992 m:

    --payload-offset 0      err rms LQR 0.80 MPC 0.72 deg (offset left +25/+19 ms); own swing
                            LQR 0.80/0.95 MPC 1.35/2.72; true LQR 0.84/0.88 MPC 1.26/1.25;
                            last line 0.86/1.25 (own 0.88/2.04)
    --payload-offset 0.026  err rms LQR 0.39 MPC 0.37 deg (offset left +0/-6 ms); own swing
                            LQR 0.78/1.75 MPC 1.00/2.75; true LQR 0.85/0.88 MPC 1.21/1.27;
                            last line 0.86/1.24 (own 1.26/1.87)

``--grid`` with the offset (true swing, own in brackets): 0.3 kg/1 m LQR 0.92/0.95 (0.92/4.58)
MPC 1.26/4.94 (1.22/5.16); 0.5 kg/1 m LQR 0.94/0.94 (0.93/4.53) MPC 1.38/1.48 (1.20/3.12);
0.3 kg/2 m LQR 0.81/0.88 (0.74/0.89) MPC 1.17/1.25 (1.05/2.76); 0.5 kg/2 m LQR 0.84/0.88
(0.80/0.93) MPC 1.27/1.27 (1.20/2.82); err rms 0.78-1.05 deg on 1 m, 0.35-0.43 on 2 m; last
line 0.89/1.75 (own 1.79/2.32). 0.3 kg/1 m flown again: MPC 1.39/1.47 (own 1.32/1.64), LQR
0.91/0.95 (0.88/4.45), last line 0.93/1.43: the 4.94 was that payload's outlier.

The own swing's return steps are held out of the 1 deg band by the EKF's 0-2 cm wander near
hover (0.65 deg on 2 m), which no offset removes.

Later on 2026-12-18 (branch h30): ``--plant`` and ``--plant-only`` grade our plant as SITL is graded, on
its true swing (the plant's own state every 10 ms, as SITL's SLUP log is the simulator's), the
companion's own figure beside it; before, SITL's true swing was compared with our plant's *own*
swing. That was the "slow drag equilibrium" of 0.3 kg / 1 m MPC (5.98 periods on step 1): it is
neither the settling metric nor a drag equilibrium (the payload's drag at 1 m/s is 0.84 deg on
0.3 kg; theta_ss, the mean of the step's last 2 s, holds it), nor the controller's swing (the
plant's true swing settles in 1.18 periods). It is the companion's position-derived swing: the
plant's vehicle position carries 2 cm of white noise, which through ``position:2`` on a 1 m line
is a swing error of 0.39 deg rms with peaks of 0.94 deg (slow: autocorrelation 0.37 after 1.5 s),
and 11.4 s into the step one such peak on top of the MPC's own slow true wander (+-0.5 deg, its
velocity wandering 0.93-1.07 m/s) crossed the 1 deg band. ``--grid --plant-only`` (lockstep,
seed 11, deterministic), periods per step on the plant's true swing, own in brackets:

    0.3 kg / 1 m  l 1.000 m  LQR 0.89/0.93 (0.85/0.86)  MPC 1.18/1.37 (5.98/1.80)  err rms 0.39 deg
    0.5 kg / 1 m  l 1.001 m  LQR 0.92/0.94 (0.86/0.89)  MPC 1.29/1.42 (1.15/1.27)  err rms 0.36-0.38
    0.3 kg / 2 m  l 2.013 m  LQR 0.83/0.85 (0.77/0.84)  MPC 1.04/1.22 (0.94/1.13)  err rms 0.17-0.19
    0.5 kg / 2 m  l 2.006 m  LQR 0.87/0.87 (0.81/0.84)  MPC 1.14/1.23 (1.01/1.13)  err rms 0.18-0.19

last lines ``on the companion's own swing: 0.84/1.80``, ``our plant like SITL's vehicle, true swing
periods LQR/MPC: 0.89/1.23``.

SITL rebuilt 2026-12-18 (same sources, docs/ardupilot-sitl.md), --speedup 1, every flight ok.
Default payload (2 m / 0.5 kg), before the MPC's position bias below: l 1.989 m (-0.5 %); true
swing LQR 0.85/0.87, MPC 1.29/1.19 (own 0.77/0.87, 1.27/1.07); err rms 0.37 deg, offset left
-2/-5 ms; last line ``ardupilot sitl swing periods LQR/MPC: 0.86/1.24``.

``--grid --plant --script`` (before the MPC's position bias; true swing, own in brackets; the
plant's true swing; ArduPilot's script on the same payload and steps):

    0.3 kg / 1 m  l 0.992 m  LQR 0.91/0.95 (0.88/4.22)  MPC 1.28/4.55 (1.21/5.18)  plant 0.89/0.93, 1.18/1.37
    0.5 kg / 1 m  l 0.990 m  LQR 0.94/0.94 (0.94/4.72)  MPC 1.38/1.54 (2.71/4.98)  plant 0.92/0.94, 1.29/1.42
    0.3 kg / 2 m  l 1.997 m  LQR 0.82/0.87 (0.75/0.83)  MPC 1.11/1.28 (0.95/1.24)  plant 0.83/0.85, 1.04/1.22
    0.5 kg / 2 m  l 1.993 m  LQR 0.85/0.87 (0.78/0.84)  MPC 1.22/1.22 (1.18/3.02)  plant 0.87/0.87, 1.14/1.23
    script (copter-slung-payload.lua, its defaults): never/never on all four, peaks 34-46 deg along
    and 5-45 across, residual 17.6-29.4 deg rms (a conical +-40 deg limit cycle)

SITL over our plant LQR 0.99-1.02, MPC 2.29 (the 4.55), 1.08, 1.06, 1.03; last lines ``on our plant
configured like SITL's vehicle (its true swing): 0.89/1.23 (SITL's true swing over it: 1.01/1.38)``,
``ArduPilot's copter-slung-payload.lua on SITL's true swing: inf periods (ours LQR/MPC 0.89/1.70)``,
``ardupilot sitl swing periods LQR/MPC: 0.89/1.70``. The 4.55 (and session 17's 4.94) is the MPC's
velocity oscillating +-0.1 m/s over 5-6 s at hover, with a quasi-static true swing of +-0.7 deg:
its estimator flew the EKF's slow position wander (the companion's swing read +-1.5 deg) as swing;
the MPC's velocity never settled on 1 m (14.8/11.6 s and never/never, 0.02-0.06 m/s off).
``--script-only --script-off`` on 2 m / 0.5 kg: the script never/never (peaks 40.5/38.0 deg), the
same flight without it (SLUP_ENABLE 0) 3.20/never (peaks 10.0/9.6 deg, residual 0.14/0.66 deg);
``--script-param SLUP_VEL_P=0.2`` 4.25/never (peaks 9.0/8.2, residual 0.47/1.32). Why the script
pumps the swing: docs/ardupilot-sitl.md, "ArduPilot's own script" (its velocity offset reaches the
vehicle 0.9-1.0 s late through AC_PosControl's offset shaping: 113 deg of the 2 m period).

With the MPC's wandering swing bias for position sources (mpc_settings.POSITION_WANDER_M_PER_SQRT_S),
``--grid --plant`` (true swing, own in brackets; the plant's true swing):

    0.3 kg / 1 m  l 0.988 m  LQR 0.92/0.95 (0.88/4.54)  MPC 1.42/1.45 (1.23/3.22)  plant 0.89/0.93, 1.22/1.38
    0.5 kg / 1 m  l 0.990 m  LQR 0.94/0.96 (0.94/4.28)  MPC 1.46/1.48 (1.36/3.37)  plant 0.92/0.94, 1.32/1.44
    0.3 kg / 2 m  l 1.997 m  LQR 0.81/0.87 (0.75/0.83)  MPC 1.09/1.27 (0.98/3.04)  plant 0.83/0.85, 1.06/1.20
    0.5 kg / 2 m  l 1.990 m  LQR 0.84/0.88 (0.78/1.63)  MPC 1.25/1.31 (1.23/1.29)  plant 0.87/0.87, 1.15/1.25

SITL over our plant LQR 0.99-1.02, MPC 1.04-1.10 (every pair within 10 %); every step within 2
periods (at most 1.48); lines within 1.2 %; err rms 0.89-1.09 deg on 1 m, 0.37-0.48 on 2 m; the
MPC's velocity on 1 m now settles in 4.8-5.1 s (0.001-0.002 m/s off), on 2 m still 8-11.5 s and
once never. Last lines ``on the companion's own swing (the payload's position against the EKF's):
1.83/1.97``, ``on our plant configured like SITL's vehicle (its true swing): 0.89/1.25 (SITL's true
swing over it: 1.01/1.07)``, ``ardupilot sitl swing periods LQR/MPC: 0.89/1.34``.
Default payload with it: l 1.991 m (-0.4 %), true LQR 0.85/0.88, MPC 1.30/1.27 (own 0.77/0.88,
1.21/2.90), err rms 0.42 deg, last line ``ardupilot sitl swing periods LQR/MPC: 0.86/1.29``.
0.3 kg / 1 m flown again: MPC 1.28/1.40 (own 2.89/3.06), LQR 0.90/0.95, MPC velocity 5.2/11.4 s,
last line 0.92/1.34: over the two flights with the bias the MPC's return step read 1.45 and 1.40,
against 4.55, 1.54 (today) and 4.94, 1.47 (session 17) without it.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

BINARY = Path(os.environ.get("ARDUPILOT_SITL", "/work/ardupilot/build/sitl/bin/arducopter"))
TREE = BINARY.parents[3] if len(BINARY.parents) > 3 else BINARY.parent  # build/sitl/bin/arducopter in the tree
COPTER_PARM = TREE / "Tools" / "autotest" / "default_params" / "copter.parm"
SITL_PORT = 5760
RELAY_PORT = 15760
TERRAIN_AMSL_M = 584  # the default home's (CMAC) altitude
LAST = "ardupilot sitl swing periods LQR/MPC"
WATCHDOG_S = 5.0


SITL_EKF_LAG_S = 0.026  # the EKF's position behind SITL's truth, measured on its POS and SIM logs (docs/ardupilot-sitl.md, 12)


def skip(reason: str) -> int:
    print(f"skipped: {reason}")
    print(f"{LAST}: skipped")
    return 0


# ---------------------------------------------------------------------- the terrain relay

def true_swing(workdir: Path, out: Path):
    """(t, theta_N, theta_E) of the true swing (vehicle s, rad), from SITL's own dataflash logs
    (``workdir/logs/*.BIN``, written while armed): the SLUP message's payload offset from the
    simulated vehicle (SIM_SlungPayload.cpp:226-269, 10 Hz, float, TimeUS on the vehicle's clock),
    i.e. the simulator's truth, not the EKF's. Also written to ``out/truth-swing.csv``."""
    import numpy as np
    from pymavlink import DFReader

    rows = []
    for log in sorted((workdir / "logs").glob("*.BIN")):
        try:
            reader = DFReader.DFReader_binary(str(log))
            while (m := reader.recv_match(type="SLUP")) is not None:
                if not m.Land and m.PD > 0.05:
                    rows.append((m.TimeUS * 1e-6, math.atan2(m.PN, m.PD), math.atan2(m.PE, m.PD)))
        except Exception as exc:  # a log cut short when SITL was stopped: what was read counts
            print(f"  (dataflash {log.name}: {type(exc).__name__}: {exc})")
    if not rows:
        return np.empty(0), np.empty(0), np.empty(0)
    arr = np.array(sorted(rows))
    out.mkdir(parents=True, exist_ok=True)
    np.savetxt(out / "truth-swing.csv", arr, delimiter=",", header="t,theta_n,theta_e", comments="", fmt="%.4f")
    return arr[:, 0], arr[:, 1], arr[:, 2]


async def relay(say) -> asyncio.AbstractServer:
    """TCP RELAY_PORT <-> SITL's SERIAL0, answering TERRAIN_REQUEST with flat ground."""
    from pymavlink.dialects.v20 import ardupilotmega as apm

    async def client(reader, writer):
        for _ in range(200):  # SITL may still be starting
            try:
                up_r, up_w = await asyncio.open_connection("127.0.0.1", SITL_PORT)
                break
            except OSError:
                await asyncio.sleep(0.1)
        else:
            writer.close()
            return
        mav = apm.MAVLink(None, srcSystem=250, srcComponent=190)
        parser = apm.MAVLink(None)
        parser.robust_parsing = True
        state = {"asked": False, "blocks": 0}

        async def down():  # SITL -> companion, answering terrain requests on the way
            while data := await up_r.read(65536):
                writer.write(data)
                for msg in parser.parse_buffer(data) or []:
                    t = msg.get_type()
                    if t == "HEARTBEAT" and msg.get_srcSystem() == 1 and not state["asked"]:
                        state["asked"] = True  # TERRAIN_REQUEST is only sent when streamed
                        up_w.write(mav.command_long_encode(1, 1, apm.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                           apm.MAVLINK_MSG_ID_TERRAIN_REQUEST, 200_000,
                                                           0, 0, 0, 0, 0).pack(mav))
                    elif t == "TERRAIN_REQUEST":
                        for bit in range(56):
                            if msg.mask & (1 << bit):
                                up_w.write(mav.terrain_data_encode(msg.lat, msg.lon, msg.grid_spacing, bit,
                                                                   [TERRAIN_AMSL_M] * 16).pack(mav))
                                state["blocks"] += 1
                    elif t == "STATUSTEXT" and "SlungPayload" in msg.text:
                        say(f"SITL: {msg.text}")

        async def up():
            while data := await reader.read(65536):
                up_w.write(data)

        try:
            await asyncio.gather(down(), up())
        except (ConnectionError, OSError, asyncio.CancelledError):
            pass
        finally:
            say(f"relay closed ({state['blocks']} terrain blocks answered)")
            writer.close()
            up_w.close()

    return await asyncio.start_server(client, "127.0.0.1", RELAY_PORT)


# ---------------------------------------------------------------------- one payload

def start_sitl(workdir: Path, length_m: float, mass_kg: float, speedup: int, extra: str = "") -> subprocess.Popen:
    workdir.mkdir(parents=True, exist_ok=True)
    parm = workdir / "slung.parm"
    parm.write_text(f"SIM_SLUP_ENABLE 1\nSIM_SLUP_WEIGHT {mass_kg}\nSIM_SLUP_LINELEN {length_m}\n"
                    f"SIM_SLUP_DRAG 1\nSIM_SLUP_SYSID 2\n{extra}")
    cmd = ["nice", "-n", "10", str(BINARY), "--model", "quad", "--speedup", str(speedup),
           "--defaults", f"{COPTER_PARM},{parm}", "-I0", "--wipe"]
    return subprocess.Popen(cmd, cwd=workdir, stdout=open(workdir / "arducopter.log", "w"), stderr=subprocess.STDOUT)


def truth_figures(plan, out: Path, truth, length_m: float = math.nan) -> dict:
    """Per damping controller: the swing settling per step (periods) on the true swing, and the
    companion's swing (the log's theta along the steps' direction) against it: rms error (deg),
    and the position offset still in it (s): the least-squares d of err = c + d v / l (a vehicle
    position lagging the payload's by d reads as a false swing d v / l)."""
    import numpy as np

    from swingdamp.frames import along
    from swingdamp.report.metrics import schedule_metrics
    from swingdamp.flights.damping import damping_schedule

    t_true, th_n, th_e = truth
    schedule, unit = damping_schedule(plan), plan.damping.unit
    out_figs = {}
    for name in plan.damping.controllers:
        log = out / f"damping-{name}.csv"
        if not log.exists() or len(t_true) < 10:
            continue
        d = np.genfromtxt(log, delimiter=",", names=True, dtype=None, encoding="utf-8")
        t = np.asarray(d["t"], dtype=float)
        theta = along(np.asarray(d["theta_n"], float), np.asarray(d["theta_e"], float), unit)
        v = along(np.asarray(d["v_n"], float), np.asarray(d["v_e"], float), unit)
        a = along(np.asarray(d["sp_a_n"], float), np.asarray(d["sp_a_e"], float), unit)
        true = along(np.interp(t, t_true, th_n), np.interp(t, t_true, th_e), unit)
        inside = (t >= t_true[0]) & (t <= t_true[-1]) & np.isfinite(theta)
        err = np.degrees(theta[inside] - true[inside])
        x = v[inside] / length_m
        ok = np.isfinite(x) & np.isfinite(err)
        resid_s = math.nan
        if ok.sum() > 10 and np.var(x[ok]) > 0:
            resid_s = float(np.polyfit(x[ok], np.radians(err[ok]), 1)[0])
        steps = schedule_metrics(t - t[0] - schedule.lead_s, v, true, a, schedule.windows, schedule.lead_s, unit,
                                 _swing_period(log))
        out_figs[name] = {"periods": [s_.get("swing_periods", math.inf) for s_ in steps],
                          "err_rms_deg": float(np.sqrt(np.mean(err ** 2))) if len(err) else math.nan,
                          "err_bias_deg": float(np.mean(err)) if len(err) else math.nan,
                          "offset_left_s": resid_s}
    return out_figs


def _swing_period(log: Path) -> float | None:
    import json

    try:
        return json.loads(log.with_suffix(".json").read_text()).get("swing_period_s")
    except (OSError, ValueError):
        return None


async def fly_one(plan, out: Path, say):
    from swingdamp.link.transports import open_link
    from swingdamp.mission import run_mission
    from swingdamp.link.vehicle import LinkVehicle

    server = await relay(say)
    try:
        link = await open_link(f"tcpout://127.0.0.1:{RELAY_PORT}")
        # SITL on this shared 2-core host stalls for tenths of a second at times (its dataflash log at
        # arming) and for seconds when the host is starved (session 11: "SITL silent for 2 s"). Its
        # simulated time stands still meanwhile (Aircraft::sync_frame_time, SIM_Aircraft.cpp:285-311:
        # one physics step per frame, the sleep debt capped at -0.1 s, so no catch-up): the world
        # pauses, no vehicle flies unattended. A 5 s telemetry watchdog instead of the 0.5 s one.
        vehicle = LinkVehicle(link, payload_vector=None, sample_time_s=plan.sample_time_s, watchdog_s=WATCHDOG_S)
        return await run_mission(vehicle, plan, out, events=SimpleNamespace(say=say), report=False)
    finally:
        server.close()


def stop_sitl(proc, work: Path, out: Path, keep: bool, say):
    """Stop SITL, read its true swing (:func:`true_swing`) from its working directory, then remove
    that directory unless ``keep``; returns the true swing."""
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
    truth = true_swing(work, out)
    if keep:
        say(f"SITL's working directory (its dataflash logs) kept: {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    return truth


def run_payload(plan, length_m: float, mass_kg: float, speedup: int, out_root: Path, keep: bool = False) -> dict:
    work = Path(tempfile.mkdtemp(prefix="swingdamp-ap-sitl-"))
    proc = start_sitl(work, length_m, mass_kg, speedup)
    t0 = time.time()
    say = lambda m: print(f"  [{time.time() - t0:6.1f} s] {m}", flush=True)  # noqa: E731
    say(f"arducopter pid {proc.pid} in {work} (SIM_SLUP_LINELEN {length_m}, SIM_SLUP_WEIGHT {mass_kg})")
    out = out_root / f"l{length_m:g}-m{mass_kg:g}"
    try:
        result = asyncio.run(fly_one(plan, out, say))
    finally:
        truth = stop_sitl(proc, work, out, keep, say)
    periods = {r.name: [s.get("swing_periods", math.inf) for s in r.steps] for r in result.damping}
    fit = result.fits.get("physical")
    return {"length": length_m, "mass": mass_kg, "status": result.status_text,
            "l_fit": fit.cable_length if fit else None, "periods": periods,
            "truth": truth_figures(plan, out, truth, length_m), "wall_s": time.time() - t0}


# ---------------------------------------------------------------------- ArduPilot's own script

SCRIPT = Path("libraries") / "AP_Scripting" / "applets" / "copter-slung-payload.lua"
SCRIPT_MODULES = Path("libraries") / "AP_Scripting" / "modules" / "MAVLink"
MAV_CMD_NAV_SCRIPT_TIME = 42702
COPTER_AUTO, COPTER_GUIDED, COPTER_LAND = 3, 4, 9
VELOCITY_MASK = 0x0DC7  # N/E/D velocities only (position, acceleration, yaw and yaw rate ignored)


def script_swing_period_s(length_m: float, mass_kg: float) -> float:
    """The free swing's period of SITL's quad (3.0 kg) and payload: the pendulum our fits identify,
    2 pi sqrt(m_Q l / (g (m_Q + m_p)))."""
    return 2 * math.pi * math.sqrt(SITL_VEHICLE_KG * length_m / (9.80665 * (SITL_VEHICLE_KG + mass_kg)))


async def fly_script(plan, say, enabled: bool = True, params: dict | None = None) -> dict:
    """ArduPilot's own slung-payload damping (``copter-slung-payload.lua``, in SITL's scripts/):
    GUIDED, arm, NAV_TAKEOFF to the plan's altitude, a mission of one NAV_SCRIPT_TIME item (the
    script acts only in AUTO while the current nav command is SCRIPT_TIME or PAYLOAD_PLACE, its .md
    and :375-380), AUTO, then the damping schedule's velocity steps streamed as GUIDED velocity
    setpoints (SCRIPT_TIME runs Guided, so SET_POSITION_TARGET_LOCAL_NED is taken: docs fact 4)
    with a D velocity from our altitude hold; the script adds its velocity offsets on top
    (AC_PosControl's scripted offsets). ``enabled`` False sets SLUP_ENABLE 0: the same flight on
    the autopilot's velocity loop alone. Returns the flight's samples (vehicle time of the
    schedule's start, LOCAL_POSITION_NED rows) and what the script said."""
    from pymavlink.dialects.v20 import ardupilotmega as apm

    reader, writer = await asyncio.open_connection("127.0.0.1", RELAY_PORT)
    mav = apm.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = apm.MAVLink(None)
    parser.robust_parsing = True
    st = {"mode": None, "armed": False, "boot_ms": 0, "lpos": None, "acks": {}, "texts": [], "req": None,
          "mission_ack": None, "params": {}, "rows": []}

    def send(msg):
        writer.write(msg.pack(mav))

    async def rx():
        while data := await reader.read(65536):
            for m in parser.parse_buffer(data) or []:
                t, src = m.get_type(), m.get_srcSystem()
                if src != 1:
                    continue
                if t == "HEARTBEAT" and m.autopilot == apm.MAV_AUTOPILOT_ARDUPILOTMEGA:
                    st["mode"], st["armed"] = m.custom_mode, bool(m.base_mode & apm.MAV_MODE_FLAG_SAFETY_ARMED)
                elif t == "LOCAL_POSITION_NED":
                    st["boot_ms"], st["lpos"] = m.time_boot_ms, m
                    st["rows"].append((m.time_boot_ms * 1e-3, m.x, m.y, m.z, m.vx, m.vy, m.vz))
                elif t == "COMMAND_ACK":
                    st["acks"][m.command] = m.result
                elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                    st["req"] = m.seq
                elif t == "MISSION_ACK":
                    st["mission_ack"] = m.type
                elif t == "PARAM_VALUE":
                    st["params"][m.param_id] = m.param_value
                elif t == "STATUSTEXT":
                    st["texts"].append(m.text)
                    if "slung" in m.text.lower() or "SlungPayload" in m.text or "script" in m.text.lower():
                        say(f"SITL: {m.text}")

    async def heartbeat():
        while True:
            send(mav.heartbeat_encode(apm.MAV_TYPE_GCS, apm.MAV_AUTOPILOT_INVALID, 0, 0, apm.MAV_STATE_ACTIVE))
            await asyncio.sleep(1.0)

    async def until(pred, timeout_s, what):
        end = time.time() + timeout_s
        while not pred():
            if time.time() > end:
                raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
            await asyncio.sleep(0.05)

    async def command(cmd, *params, timeout_s=3.0, retries=1):
        for _ in range(retries):
            st["acks"].pop(cmd, None)
            send(mav.command_long_encode(1, 1, cmd, 0, *(list(params) + [0] * (7 - len(params)))))
            try:
                await until(lambda: cmd in st["acks"], timeout_s, f"COMMAND_ACK {cmd}")
            except TimeoutError:
                continue
            if st["acks"][cmd] == apm.MAV_RESULT_ACCEPTED:
                return True
            await asyncio.sleep(1.0)
        return False

    async def set_param(name, value):
        st["params"].pop(name, None)
        for _ in range(5):
            send(mav.param_set_encode(1, 1, name.encode(), float(value), apm.MAV_PARAM_TYPE_REAL32))
            try:
                await until(lambda: name in st["params"], 2.0, f"PARAM_VALUE {name}")
                return st["params"][name]
            except TimeoutError:
                pass
        raise TimeoutError(f"no PARAM_VALUE for {name}")

    tasks = [asyncio.create_task(rx()), asyncio.create_task(heartbeat())]
    try:
        await until(lambda: st["mode"] is not None, 60, "the autopilot's HEARTBEAT")
        try:  # scripting starts a few seconds after boot; the script's SLUP_ parameters exist only then
            await until(lambda: any("copter-slung-payload script loaded" in t for t in st["texts"]), 60,
                        "the script's 'loaded'")
        except TimeoutError:
            say("no 'copter-slung-payload script loaded' in 60 s")
        send(mav.command_long_encode(1, 1, apm.MAV_CMD_SET_MESSAGE_INTERVAL, 0, apm.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                     20_000, 0, 0, 0, 0, 0))
        await set_param("SLUP_ENABLE", 1 if enabled else 0)  # the script's own parameter (it is loaded)
        await set_param("SLUP_SYSID", 2)
        for name, value in (params or {}).items():
            say(f"{name} = {await set_param(name, value):g}")
        say("GUIDED and arming (refused until the EKF uses GPS)")
        for _ in range(60):  # SITL's RC mode switch puts it back in STABILIZE once, when RC input starts
            if st["mode"] != COPTER_GUIDED:
                await command(apm.MAV_CMD_DO_SET_MODE, apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED)
                await asyncio.sleep(0.5)
            if st["mode"] == COPTER_GUIDED and await command(apm.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=3.0):
                break
            await asyncio.sleep(1.0)
        else:
            raise RuntimeError("GUIDED and arming refused for 2 minutes")
        alt = plan.takeoff_altitude_m
        if not await command(apm.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt):
            raise RuntimeError("NAV_TAKEOFF refused")
        await until(lambda: st["lpos"] is not None and -st["lpos"].z > 0.95 * alt, 60, "the takeoff altitude")
        await asyncio.sleep(3.0)
        # the mission: home (seq 0, overwritten by Copter) and one NAV_SCRIPT_TIME (timeout 255 s, its most: a uint8)
        items = [(apm.MAV_CMD_NAV_WAYPOINT, apm.MAV_FRAME_GLOBAL, (0, 0, 0, 0)),
                 (MAV_CMD_NAV_SCRIPT_TIME, apm.MAV_FRAME_MISSION, (0, 255, 0, 0))]
        st["req"], st["mission_ack"] = None, None
        send(mav.mission_count_encode(1, 1, len(items), apm.MAV_MISSION_TYPE_MISSION))
        while st["mission_ack"] is None:
            await until(lambda: st["req"] is not None or st["mission_ack"] is not None, 10, "MISSION_REQUEST")
            if st["req"] is not None:
                seq, st["req"] = st["req"], None
                cmd, frame, (p1, p2, p3, p4) = items[seq]
                send(mav.mission_item_int_encode(1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4, 0, 0, 0.0,
                                                 apm.MAV_MISSION_TYPE_MISSION))
        if st["mission_ack"] != apm.MAV_MISSION_ACCEPTED:
            raise RuntimeError(f"mission refused ({st['mission_ack']})")
        z_ref = st["lpos"].z
        if not await command(apm.MAV_CMD_DO_SET_MODE, apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_AUTO):
            raise RuntimeError("AUTO refused")
        say(f"AUTO, NAV_SCRIPT_TIME (SLUP_ENABLE {int(enabled)}); the damping schedule's steps as velocities")
        schedule, unit = damping_schedule_of(plan), plan.damping.unit
        t0 = st["boot_ms"] * 1e-3
        end = t0 + schedule.windows[-1].t1_s
        while st["boot_ms"] * 1e-3 < end:
            tv = st["boot_ms"] * 1e-3 - t0
            v_n = v_e = 0.0
            for w in schedule.windows:
                if w.t0_s <= tv:
                    v_n, v_e = w.v_to
            vz = max(-1.0, min(1.0, 1.0 * (z_ref - st["lpos"].z)))
            send(mav.set_position_target_local_ned_encode(st["boot_ms"], 1, 1, apm.MAV_FRAME_LOCAL_NED, VELOCITY_MASK,
                                                          0, 0, 0, v_n, v_e, vz, 0, 0, 0, 0, 0))
            await asyncio.sleep(0.05)
        await command(apm.MAV_CMD_DO_SET_MODE, apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_LAND)
        await until(lambda: not st["armed"], 60, "the landing")
        return {"t0": t0, "rows": st["rows"], "texts": st["texts"], "unit": unit}
    finally:
        for t in tasks:
            t.cancel()
        writer.close()


def damping_schedule_of(plan):
    from swingdamp.flights.damping import damping_schedule

    return damping_schedule(plan)


def script_figures(plan, flight: dict, truth, length_m: float, mass_kg: float) -> list[dict]:
    """The script flight's swing settling per step (periods of the free swing), on SITL's true
    swing, read by the same metric as ours (report.metrics.schedule_metrics) on the plan's Ts grid."""
    import numpy as np

    from swingdamp.frames import along
    from swingdamp.report.metrics import schedule_metrics

    t_true, th_n, th_e = truth
    rows = np.array(flight["rows"])
    if len(t_true) < 10 or len(rows) < 10:
        return []
    schedule, unit, ts = damping_schedule_of(plan), flight["unit"], plan.sample_time_s
    t = np.arange(flight["t0"], flight["t0"] + schedule.windows[-1].t1_s, ts)
    v = along(np.interp(t, rows[:, 0], rows[:, 4]), np.interp(t, rows[:, 0], rows[:, 5]), unit)
    theta = along(np.interp(t, t_true, th_n), np.interp(t, t_true, th_e), unit)
    cross = along(np.interp(t, t_true, th_n), np.interp(t, t_true, th_e), (-unit[1], unit[0]))
    return schedule_metrics(t - flight["t0"] - schedule.lead_s, v, theta, np.zeros_like(t), schedule.windows,
                            schedule.lead_s, unit, script_swing_period_s(length_m, mass_kg), theta_cross=cross)


def run_script(plan, length_m: float, mass_kg: float, speedup: int, out_root: Path, enabled: bool = True,
               keep: bool = False, params: dict | None = None) -> dict:
    """SITL with ArduPilot's script in its scripts/ (SCR_ENABLE 1), one flight of :func:`fly_script`."""
    work = Path(tempfile.mkdtemp(prefix="swingdamp-ap-script-"))
    (work / "scripts" / "modules" / "MAVLink").mkdir(parents=True)
    shutil.copy(TREE / SCRIPT, work / "scripts")
    for f in (TREE / SCRIPT_MODULES).glob("*.lua"):
        shutil.copy(f, work / "scripts" / "modules" / "MAVLink")
    proc = start_sitl(work, length_m, mass_kg, speedup, extra="SCR_ENABLE 1\n")
    t0 = time.time()
    say = lambda m: print(f"  [{time.time() - t0:6.1f} s] {m}", flush=True)  # noqa: E731
    say(f"arducopter pid {proc.pid} in {work} with {SCRIPT.name} (SLUP_ENABLE {int(enabled)})")
    out = out_root / f"script{int(enabled)}-l{length_m:g}-m{mass_kg:g}"
    flight, error = None, None

    async def both():
        server = await relay(say)
        try:
            return await fly_script(plan, say, enabled, params)
        finally:
            server.close()

    try:
        flight = asyncio.run(both())
    except Exception as exc:  # noqa: BLE001 - the figure is then missing, and why is printed
        error = f"{type(exc).__name__}: {exc}"
    finally:
        truth = stop_sitl(proc, work, out, keep, say)
    steps = script_figures(plan, flight, truth, length_m, mass_kg) if flight else []
    said = [t for t in (flight or {}).get("texts", []) if "slung-payload" in t.lower()]
    return {"periods": [s_.get("swing_periods", math.inf) for s_ in steps], "error": error, "said": said,
            "peak_deg": [s_["peak_theta_deg"] for s_ in steps], "cross_deg": [s_["cross_peak_theta_deg"] for s_ in steps],
            "residual_deg": [s_["residual_swing_rms_deg"] for s_ in steps], "wall_s": time.time() - t0}


# SITL's quad (libraries/SITL/SIM_Frame.h:85-114, SIM_Frame.cpp:603-607): 3.0 kg, 0.35 m diagonal,
# 15.08 m/s at 45 degrees of tilt (its drag), hovering at about 0.42 of full thrust with the payload
# (ATTITUDE_TARGET's thrust on these flights); SIM_SLUP_DRAG's 0.07 m^2 sphere for the payload
SITL_VEHICLE_KG = 3.0
SITL_ARM_M = 0.35 / 2
SITL_DRAG_AREA_M2 = 2 * SITL_VEHICLE_KG * 9.80665 / (1.225 * 15.08 ** 2)  # C_D A: drag = m g at 15.08 m/s
SITL_HOVER_SHARE = 0.42
PAYLOAD_DRAG_AREA_M2 = 0.07


def sitl_like_scenario(length_m: float, mass_kg: float, seed: int = 11):
    """Our plant's scenario with SITL's vehicle and payload (the constants above). The inertia is
    not SITL's (0.023 kg m^2 about x): it is scaled so that the rotors' angular acceleration
    authority is our airframe's, for which the plant's attitude and rate gains are tuned (SITL's
    rate loop is tuned for its own; its attitude follows its shaped target within 5 ms on these
    flights, the grey box's fit)."""
    from swingdamp.sim.params import PayloadParams, Scenario, VehicleParams

    base = VehicleParams()
    thrust = (SITL_VEHICLE_KG + mass_kg) * 9.80665 / (4 * SITL_HOVER_SHARE)
    scale = (thrust * SITL_ARM_M) / (base.max_thrust_per_motor_n * base.arm_length_m)
    vehicle = dataclasses.replace(base, mass_kg=SITL_VEHICLE_KG, arm_length_m=SITL_ARM_M,
                                  max_thrust_per_motor_n=thrust, inertia_kgm2=tuple(j * scale for j in base.inertia_kgm2),
                                  drag_area_m2=(SITL_DRAG_AREA_M2, SITL_DRAG_AREA_M2, 1.5 * SITL_DRAG_AREA_M2))
    payload = PayloadParams(mass_kg=mass_kg, cable_length_m=length_m, drag_area_m2=PAYLOAD_DRAG_AREA_M2)
    return Scenario(vehicle=vehicle, payload=payload, seed=seed, name=f"sitl-like-l{length_m:g}-m{mass_kg:g}")


def run_plant(plan, length_m: float, mass_kg: float, out_root: Path) -> dict:
    """The same mission in lockstep on our plant speaking ArduPilot, configured like SITL's vehicle,
    graded like SITL: on the plant's true swing (its own state, every 10 ms, as SITL's SLUP log is
    the simulator's), the companion's own figure beside it."""
    import numpy as np

    from swingdamp.mission import run_mission
    from swingdamp.sim.lockstep import lockstep_vehicle

    t0 = time.time()
    out = out_root / f"plant-l{length_m:g}-m{mass_kg:g}"
    scenario = sitl_like_scenario(length_m, mass_kg)
    vehicle = lockstep_vehicle(plan, scenario, autopilot="ardupilot")
    plant, rows = vehicle.plant, []
    step = plant.step

    def step_and_record():  # the plant's truth at 100 Hz (SITL's SLUP: 10 Hz), on the vehicle's clock
        step()
        if plant.tick % 5 == 0:
            tr = plant.truth()
            rows.append((plant.time_s, *tr.payload_angles_rad))

    plant.step = step_and_record
    result = asyncio.run(run_mission(vehicle, plan, out, meta={"plant": "lockstep", "scenario": scenario},
                                     report=False))
    arr = np.array(rows) if rows else np.empty((0, 3))
    ok = np.isfinite(arr).all(axis=1)
    truth = (arr[ok, 0], arr[ok, 1], arr[ok, 2])
    periods = {r.name: [s.get("swing_periods", math.inf) for s in r.steps] for r in result.damping}
    fit = result.fits.get("physical")
    return {"status": result.status_text, "l_fit": fit.cable_length if fit else None, "periods": periods,
            "truth": truth_figures(plan, out, truth, length_m), "wall_s": time.time() - t0}


def mean(values) -> float:
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else math.nan


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plan", default=str(ROOT / "flightplans" / "quick_id_then_damp.toml"))
    ap.add_argument("--length", type=float, default=2.0, help="SIM_SLUP_LINELEN (m)")
    ap.add_argument("--mass", type=float, default=0.5, help="SIM_SLUP_WEIGHT (kg)")
    ap.add_argument("--grid", action="store_true", help="1 m and 2 m lines x 0.3 kg and 0.5 kg")
    ap.add_argument("--speedup", type=int, default=1, help="SITL's --speedup (the companion follows its clock)")
    ap.add_argument("--out", default=None, help="run folders (default: a temporary folder)")
    ap.add_argument("--keep-sitl", action="store_true", help="keep SITL's working directory (its dataflash logs)")
    ap.add_argument("--plant", action="store_true",
                    help="also fly each payload on our plant speaking ArduPilot, configured like SITL's vehicle")
    ap.add_argument("--plant-only", action="store_true", help="only our plant (no SITL): --plant's half alone")
    ap.add_argument("--payload-offset", type=float, default=SITL_EKF_LAG_S,
                    help="the plan's flight.payload_position_offset_s (s): how far the EKF's position lags the "
                         "payload's (default SITL's measured 0.026; 0 for none)")
    ap.add_argument("--script", action="store_true",
                    help="also fly ArduPilot's own copter-slung-payload.lua on each payload (AUTO, NAV_SCRIPT_TIME, "
                         "the same steps as velocity setpoints) and grade SITL's true swing the same way")
    ap.add_argument("--script-only", action="store_true", help="only ArduPilot's script (no flight of ours)")
    ap.add_argument("--script-off", action="store_true",
                    help="with --script-only: also the same flight with the script disabled (SLUP_ENABLE 0)")
    ap.add_argument("--script-param", action="append", metavar="NAME=VALUE",
                    help="a parameter of the script's (e.g. SLUP_VEL_P=0.2; default: the script's own defaults)")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.plant_only:
        return plant_only(args)
    if not BINARY.exists():
        return skip(f"no ArduPilot SITL build at {BINARY} (docs/ardupilot-sitl.md; ARDUPILOT_SITL overrides)")
    if not args.inside:  # into a network namespace of our own, loopback up
        if shutil.which("unshare") is None or shutil.which("ip") is None:
            return skip("unshare or ip not found (SITL must run in a network namespace of its own)")
        inner = " ".join([sys.executable, str(Path(__file__).resolve()), "--inside", *(argv or sys.argv[1:])])
        rc = subprocess.run(["unshare", "-n", "sh", "-c", f"ip link set lo up && exec {inner}"]).returncode
        if rc == 126 or rc == 1 and os.geteuid() != 0:
            return skip("cannot make a network namespace (unshare -n needs root or user namespaces)")
        return rc
    from swingdamp.plan.flight_plan import load_plan

    plan = dataclasses.replace(load_plan(args.plan), autopilot="ardupilot", payload_angles="position:2",
                               payload_position_offset_s=args.payload_offset,
                               connection=f"tcpout://127.0.0.1:{RELAY_PORT}", heartbeat_timeout_s=60.0)
    out_root = Path(args.out or tempfile.mkdtemp(prefix="swingdamp-ap-runs-"))
    payloads = [(l, m) for l in (1.0, 2.0) for m in (0.3, 0.5)] if args.grid else [(args.length, args.mass)]
    if args.script_only:
        return script_only(args, plan, payloads, out_root)
    rows = []
    for length, mass in payloads:
        print(f"payload {mass:g} kg on {length:g} m: flying {Path(args.plan).name} against ArduPilot SITL", flush=True)
        row = run_payload(plan, length, mass, args.speedup, out_root, args.keep_sitl)
        rows.append(row)
        l_fit = row["l_fit"]
        err = f"{100 * (l_fit / length - 1):+.1f} %" if l_fit else "n/a"
        print(f"  status {row['status']}; fitted l = {l_fit if l_fit is None else round(l_fit, 3)} m ({err} of "
              f"SIM_SLUP_LINELEN); swing periods " + ", ".join(
                  f"{n} {'/'.join(f'{p:.2f}' for p in ps)}" for n, ps in row["periods"].items())
              + f"; {row['wall_s']:.0f} s", flush=True)
        for n, tf in row["truth"].items():
            print(f"  {n} on the true swing (SITL's SLUP log): periods {'/'.join(f'{p:.2f}' for p in tf['periods'])}; "
                  f"the companion's swing against it: rms {tf['err_rms_deg']:.2f} deg, mean "
                  f"{tf['err_bias_deg']:+.2f} deg, position offset left in it {1000 * tf['offset_left_s']:+.0f} ms",
                  flush=True)
        if args.plant:
            # the plant's vehicle position has no lag behind its payload's: SITL's 0.026 s offset there
            # is a false swing of 0.026 v / l (on 1 m: -0.65 deg mean, and status "degraded")
            row["plant"] = run_plant(dataclasses.replace(plan, payload_position_offset_s=0.0), length, mass, out_root)
            print_plant(row["plant"], row["truth"])
        if args.script:
            row["script"] = run_script(plan, length, mass, args.speedup, out_root, True, args.keep_sitl,
                                       script_params(args))
            print_script(row["script"], row["truth"])
    print(f"run folders: {out_root}")
    own = [mean(mean(r["periods"].get(n, [])) for r in rows) for n in ("LQR", "MPC")]
    print(f"on the companion's own swing (the payload's position against the EKF's): {own[0]:.2f}/{own[1]:.2f}")
    true = [mean(mean(r["truth"].get(n, {}).get("periods", [math.nan])) for r in rows) for n in ("LQR", "MPC")]
    if args.plant:
        on_plant = [mean(mean(r["plant"]["truth"].get(n, {}).get("periods", [math.nan])) for r in rows)
                    for n in ("LQR", "MPC")]
        print(f"on our plant configured like SITL's vehicle (its true swing): {on_plant[0]:.2f}/{on_plant[1]:.2f} "
              f"(SITL's true swing over it: {true[0] / on_plant[0]:.2f}/{true[1] / on_plant[1]:.2f})")
    if args.script:
        scr = mean(mean(r["script"]["periods"]) if r["script"]["periods"] else None for r in rows)
        print(f"ArduPilot's copter-slung-payload.lua on SITL's true swing: {scr:.2f} periods (ours LQR/MPC "
              f"{true[0]:.2f}/{true[1]:.2f})")
    print(f"{LAST}: {true[0]:.2f}/{true[1]:.2f}")
    return 0


def print_script(script: dict, truth: dict | None = None) -> None:
    if script["error"]:
        print(f"  ArduPilot's script: the flight failed: {script['error']}", flush=True)
    fmt = lambda key, f: "/".join(f.format(p) for p in script.get(key, [])) or "-"  # noqa: E731
    print(f"  ArduPilot's copter-slung-payload.lua on the true swing: periods {fmt('periods', '{:.2f}')}; peak "
          f"{fmt('peak_deg', '{:.1f}')} deg along the steps, {fmt('cross_deg', '{:.1f}')} across; residual swing "
          f"(last 2 s, rms) {fmt('residual_deg', '{:.2f}')} deg; it said: {'; '.join(script['said']) or '-'}; "
          f"{script['wall_s']:.0f} s" + "".join(
              f"; ours {n} {'/'.join(f'{p:.2f}' for p in tf['periods'])}" for n, tf in (truth or {}).items()),
          flush=True)


def script_params(args) -> dict:
    """``--script-param NAME=VALUE`` (repeatable): the script's SLUP_* parameters, set after it loaded."""
    out = {}
    for item in args.script_param or []:
        name, _, value = item.partition("=")
        out[name.strip().upper()] = float(value)
    return out


def script_only(args, plan, payloads, out_root: Path) -> int:
    """ArduPilot's script alone (and with ``--script-off`` the same flight without it)."""
    figs = {True: [], False: []}
    for length, mass in payloads:
        for enabled in (True, False) if args.script_off else (True,):
            print(f"payload {mass:g} kg on {length:g} m: ArduPilot's copter-slung-payload.lua "
                  f"{'enabled' if enabled else 'disabled (SLUP_ENABLE 0)'}", flush=True)
            r = run_script(plan, length, mass, args.speedup, out_root, enabled, args.keep_sitl, script_params(args))
            print_script(r)
            figs[enabled].append(mean(r["periods"]) if r["periods"] else None)
    print(f"run folders: {out_root}")
    line = f"ArduPilot's copter-slung-payload.lua on SITL's true swing: {mean(figs[True]):.2f} periods"
    if args.script_off:
        line += f" (the same flight with the script disabled: {mean(figs[False]):.2f})"
    print(line)
    return 0


def print_plant(plant: dict, truth: dict | None = None) -> None:
    """Our plant's figures: the companion's own swing, then (as for SITL) the plant's true swing,
    and with ``truth`` (SITL's) the ratio of SITL's true swing over the plant's true swing."""
    print(f"  our plant like SITL's vehicle: status {plant['status']}; fitted l = "
          f"{plant['l_fit'] if plant['l_fit'] is None else round(plant['l_fit'], 3)} m; swing periods " + ", ".join(
              f"{n} {'/'.join(f'{p:.2f}' for p in ps)}" for n, ps in plant["periods"].items())
          + f"; {plant['wall_s']:.0f} s", flush=True)
    for n, tf in plant.get("truth", {}).items():
        print(f"  {n} on our plant's true swing: periods {'/'.join(f'{p:.2f}' for p in tf['periods'])}; the "
              f"companion's swing against it: rms {tf['err_rms_deg']:.2f} deg, mean {tf['err_bias_deg']:+.2f} deg",
              flush=True)
        sitl = (truth or {}).get(n, {}).get("periods")
        if sitl:
            print(f"  {n}: SITL's true swing over our plant's: {mean(sitl) / mean(tf['periods']):.2f} "
                  f"(target within 30 %)", flush=True)


def plant_only(args) -> int:
    from swingdamp.plan.flight_plan import load_plan

    plan = dataclasses.replace(load_plan(args.plan), autopilot="ardupilot", payload_angles="position:2")
    out_root = Path(args.out or tempfile.mkdtemp(prefix="swingdamp-ap-runs-"))
    payloads = [(l, m) for l in (1.0, 2.0) for m in (0.3, 0.5)] if args.grid else [(args.length, args.mass)]
    rows = []
    for length, mass in payloads:
        print(f"payload {mass:g} kg on {length:g} m: flying {Path(args.plan).name} on our plant like SITL's vehicle",
              flush=True)
        rows.append(run_plant(plan, length, mass, out_root))
        print_plant(rows[-1])
    lqr, mpc = (mean(mean(r["truth"].get(n, {}).get("periods", [math.nan])) for r in rows) for n in ("LQR", "MPC"))
    own = [mean(mean(r["periods"].get(n, [])) for r in rows) for n in ("LQR", "MPC")]
    print(f"run folders: {out_root}")
    print(f"on the companion's own swing: {own[0]:.2f}/{own[1]:.2f}")
    print(f"our plant like SITL's vehicle, true swing periods LQR/MPC: {lqr:.2f}/{mpc:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
