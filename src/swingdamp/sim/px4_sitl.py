"""Real PX4 SITL flying the plant: the simulator_mavlink TCP server and a runner that starts PX4.

``serve_px4(scenario)`` listens on TCP 4560 (PX4 connects to it), and runs the lockstep of
:mod:`swingdamp.sim.hil`: after PX4's first message, HIL_SENSOR (and HIL_GPS) for the plant's time, PX4's
HIL_ACTUATOR_CONTROLS, one plant step, and again. Until PX4's mixer answers (while it boots)
the plant steps on after ``BOOT_WAIT_S`` of wall time without an answer, with its motors off. The
payload sensor's DEBUG_VECT goes to PX4's payload MAVLink port (UDP 14280), from where PX4
streams it to the companion.

``start_px4(px4_dir, workdir, scenario)`` starts ``build/px4_sitl_default/bin/px4`` from a PX4
tree (``PX4_SITL_DIR``) with the airframe none_iris (10016) and the parameters that make its
control allocation the plant's (:func:`swingdamp.sim.hil.px4_parameters`), in a fresh working directory;
it is stopped by its pid (:func:`stop`).
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from swingdamp.sim.hil import PAYLOAD_HZ, HilSimulator, px4_parameters
from swingdamp.sim.params import Scenario

M = mavlink
HIL_PORT = 4560
PX4_PAYLOAD_PORT = 14280  # PX4 SITL instance 0's "onboard payload" MAVLink instance listens here
BOOT_WAIT_S = 0.05  # wall time to wait for PX4's answer before stepping on (PX4 booting)
ANSWER_WAIT_S = 2.0  # once PX4 answers: this long without an answer and the link is lost


class Px4SitlError(RuntimeError):
    """PX4 SITL cannot be started or lost: one line for the user."""


@dataclass
class LockstepStats:
    steps: int = 0
    answered: int = 0
    started_wall: float = field(default_factory=time.monotonic)

    def speed(self, sim: HilSimulator) -> float:
        return sim.time_us * 1e-6 / max(time.monotonic() - self.started_wall, 1e-9)


async def serve_px4(scenario: Scenario, port: int = HIL_PORT, payload_port: int = PX4_PAYLOAD_PORT,
                    say=print, stop: asyncio.Event | None = None, stats: LockstepStats | None = None,
                    speed: float | None = None) -> None:
    """Serve one PX4 connection until it closes (or ``stop`` is set). ``speed``: at most this
    much vehicle time per wall time (the companion and PX4's own timeouts, stretched by
    PX4_SIM_SPEED_FACTOR, assume a pace); None: as fast as PX4 answers."""
    stop = stop or asyncio.Event()
    stats = stats or LockstepStats()
    done = asyncio.Event()

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        say(f"PX4 connected from {writer.get_extra_info('peername')}")
        try:
            await lockstep(reader, writer, scenario, payload_port, say, stop, stats, speed)
        finally:
            writer.close()
            done.set()

    server = await asyncio.start_server(handle, "0.0.0.0", port)
    say(f"waiting for PX4 SITL on TCP {port} (simulator_mavlink), scenario {scenario.name!r}")
    async with server:
        waiter = asyncio.create_task(stop.wait())
        finished = asyncio.create_task(done.wait())
        await asyncio.wait({waiter, finished}, return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        finished.cancel()


async def lockstep(reader, writer, scenario: Scenario, payload_port: int, say, stop: asyncio.Event,
                   stats: LockstepStats, speed: float | None = None) -> None:
    sim = HilSimulator(scenario)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=M.MAV_COMP_ID_ALL)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    side_mav = M.MAVLink(None, srcSystem=1, srcComponent=M.MAV_COMP_ID_PERIPHERAL)
    payload_every = max(1, int(round(1e6 / PAYLOAD_HZ / sim.step_us)))
    pending: list = []

    async def next_message(timeout: float):
        while not pending:
            data = await asyncio.wait_for(reader.read(4096), timeout)
            if not data:
                raise ConnectionError("PX4 closed the simulator connection")
            for m in parser.parse_buffer(data) or []:
                pending.append(m)
        return pending.pop(0)

    await next_message(30.0)  # PX4's HEARTBEAT: it is ready for sensor data
    stats.started_wall = time.monotonic()  # the pace counts from here
    answering = False
    last_report = time.monotonic()
    while not stop.is_set():
        writer.write(b"".join(m.pack(mav) for m in sim.sensor_messages()))
        await writer.drain()
        if sim.steps % payload_every == 0:
            side.sendto(sim.payload_message().pack(side_mav), ("127.0.0.1", payload_port))
        answered = False
        deadline = time.monotonic() + (ANSWER_WAIT_S if answering else BOOT_WAIT_S)
        while not answered:
            try:
                m = await next_message(max(deadline - time.monotonic(), 0.0))
            except asyncio.TimeoutError:
                if answering:
                    raise ConnectionError(f"PX4 stopped answering at t = {sim.time_us * 1e-6:.2f} s") from None
                break
            if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                sim.on_actuators(m)
                answered = answering = True
                stats.answered += 1
        if not answered:
            sim.step()
        stats.steps += 1
        if speed:  # pace: vehicle time never runs ahead of speed x wall time
            ahead = sim.time_us * 1e-6 / speed - (time.monotonic() - stats.started_wall)
            if ahead > 0.002:
                await asyncio.sleep(ahead)
        if time.monotonic() - last_report > 10.0:
            last_report = time.monotonic()
            x = sim.plant.x
            say(f"t = {sim.time_us * 1e-6:7.1f} s, {stats.speed(sim):.1f}x real time, armed {sim.armed}, "
                f"altitude {-x[2]:.2f} m, motors {', '.join(f'{c:.2f}' for c in sim.motor_commands)}")
    side.close()


def start_px4(px4_dir: str | Path, workdir: str | Path, scenario: Scenario, speed: float = 1.0,
              extra_params: dict | None = None) -> subprocess.Popen:
    """Start PX4 SITL (instance 0, none_iris, headless) in ``workdir``; its output goes to
    ``workdir/px4.log``. Px4SitlError when the build is missing."""
    px4_dir = Path(px4_dir)
    binary = px4_dir / "build" / "px4_sitl_default" / "bin" / "px4"
    etc = px4_dir / "build" / "px4_sitl_default" / "etc"
    if not binary.is_file():
        raise Px4SitlError(f"no PX4 SITL build at {binary} (build px4_sitl_default: see ../shared/PX4-SITL.md)")
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PX4_SIM_MODEL="none_iris", HEADLESS="1", PX4_SIM_SPEED_FACTOR=f"{speed:g}")
    for name, value in {**px4_parameters(scenario), **(extra_params or {})}.items():
        env[f"PX4_PARAM_{name}"] = f"{value:g}"
    log = open(workdir / "px4.log", "w")
    return subprocess.Popen([str(binary), "-d", "-i", "0", "-w", str(workdir), str(etc)], cwd=workdir, env=env,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Stop a started process (and its group) by its pid: SIGINT, then SIGKILL."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout_s)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout_s)
