"""The companion flying the plant in this process, in lockstep: :class:`LockstepVehicle` (the
:class:`swingdamp.link.vehicle.Vehicle` the stages fly, over the plant's own autopilot protocol),
:func:`lockstep_vehicle` (the plant of a scenario, for a plan) and :func:`run_lockstep` (the whole
mission). It lives on the plant's side: the demo, the campaign, the tests and the benchmarks
import it; the product (src/swingdamp/) flies only through a link and never imports the plant.
"""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

from swingdamp.link.transports import SESSION_MSG_IDS, MavlinkCodec
from swingdamp.mission import MissionResult, run_mission
from swingdamp.plan.flight_plan import FlightPlan
from swingdamp.link.session import VehicleError
from swingdamp.link.vehicle import SessionVehicle
from swingdamp.sim.faults import DelayLine
from swingdamp.sim.plant import Plant
from swingdamp.sim.protocols import protocol_for


class LockstepVehicle(SessionVehicle):
    """The plant's PX4 protocol in this process, in lockstep: vehicle time advances (one 2 ms
    plant tick at a time) only while the companion waits, and every message crosses as MAVLink
    bytes. The session's clock is vehicle time, so timeouts and retries are deterministic.

    ``plant`` is a :class:`swingdamp.sim.plant.Plant`. Nothing here paces against the wall clock.
    """

    description = "lockstep plant"
    YIELD_EVERY_S = 0.1  # vehicle time between yields to the event loop (signals, other tasks)
    POLL_TICKS = 5  # plant ticks (2 ms) between polls of the session's timers: 10 ms

    def __init__(self, plant, *, plant_signing_key: bytes | None = None, faults=None, **kw):
        super().__init__(**kw)
        self.plant = plant
        self.protocol = protocol_for(plant, signing_key=plant_signing_key)  # PX4's, or ArduPilot's
        # a faulty link between the two (swingdamp.sim.faults.LinkFaults, or a (down, up) pair), in vehicle time
        if faults is not None and not isinstance(faults, tuple):
            faults = (faults, dataclasses.replace(faults, seed=faults.seed + 1))
        self.link_faults = faults
        self._down = DelayLine(faults[0], 0) if faults else None  # plant -> companion
        self._up = DelayLine(faults[1], 1) if faults else None  # companion -> plant
        self._codec = MavlinkCodec(*self.session.own, wanted=SESSION_MSG_IDS)  # ours out, the plant's in
        self._next_yield = 0.0
        self._held: list[bytes] | None = None  # frames waiting for us during stall()

    async def __aenter__(self) -> "LockstepVehicle":
        return self

    async def __aexit__(self, *exc) -> None:
        return None

    def _now(self) -> float:
        return self.plant.time_s

    @property
    def codec(self) -> MavlinkCodec:
        return self._codec

    def _deliver(self, frames: list[bytes]) -> None:
        if self._held is not None:  # a stall of ours (stall()): the frames wait
            self._held.extend(frames)
            return
        session, now, decode = self.session, self.plant.time_s, self._codec.decode
        for frame in frames:
            for msg in decode(frame):
                session.on_message(msg, now)

    def _flush(self) -> None:
        encode, now = self._codec.encode, self.plant.time_s
        msgs = self.session.poll(now)
        while msgs:
            for msg in msgs:
                self._to_plant(encode(msg))
            msgs = self.session.poll(now) if self.session.has_output() else []

    def _to_plant(self, frame: bytes) -> None:
        if self._up is None:
            self._deliver(self.protocol.receive_datagram(frame))
        else:
            self._up.push(frame, self.plant.time_s)

    def _to_companion(self, frames: list[bytes]) -> None:
        if self._down is None:
            self._deliver(frames)
        else:
            for f in frames:
                self._down.push(f, self.plant.time_s)

    def _step(self) -> None:
        plant, proto = self.plant, self.protocol
        plant.step()
        if self._up is not None:  # what the faulty link delivers now, each way
            now = plant.time_s
            for frame in self._up.due(now):
                self._to_companion(proto.receive_datagram(frame))
            self._deliver(self._down.due(now))
        if proto.pending():
            self._to_companion(proto.poll())
        # what the messages just delivered asked for (a reply) goes at once; the session's timers
        # (keep-alive, heartbeat, retries, watchdog) are polled every POLL_TICKS
        if self._held is None and (self.session.has_output() or plant.tick % self.POLL_TICKS == 0):
            self._flush()

    def stall(self, seconds: float) -> None:
        """The companion's loop stops for ``seconds`` of vehicle time (tests of what a stall of
        ours costs): the plant flies on, its frames wait as they would in a socket buffer, then
        the session hears of the stall (as a loop monitor would tell it) and reads them."""
        self._held = []
        end = self.plant.time_s + seconds
        try:
            while self.plant.time_s < end:
                self._step()
        finally:
            held, self._held = self._held, None
        self.session.note_stall(self.plant.time_s)
        self._deliver(held)

    async def _wait_until(self, predicate, timeout_s: float, what: str, allow_lost: bool = False,
                          on_position: bool = False):
        """Advance the plant until ``predicate()`` holds or ``timeout_s`` of vehicle time passed."""
        deadline = self.plant.time_s + timeout_s
        while True:
            self._check(allow_lost)
            value = predicate()
            if value:
                return value
            if self.plant.time_s >= deadline:
                raise VehicleError(f"timed out after {timeout_s:g} s (vehicle time) waiting for {what}")
            self._step()
            if self.plant.time_s >= self._next_yield:
                self._next_yield = self.plant.time_s + self.YIELD_EVERY_S
                await asyncio.sleep(0)


def lockstep_vehicle(plan: FlightPlan, scenario, signing_key: bytes | None = None, autopilot: str | None = None):
    """The plant of ``scenario`` (a :class:`swingdamp.sim.params.Scenario`) in this process, in lockstep;
    with ``signing_key`` both sides hold it and sign. ``autopilot``: what the plant speaks as
    ("px4", "ardupilot"; default: the plan's, PX4 for "auto")."""
    if autopilot is None:
        autopilot = "ardupilot" if plan.autopilot == "ardupilot" else "px4"
    plant = Plant(scenario, autopilot=autopilot)
    plant.warm_up()
    return LockstepVehicle(plant, payload_vector=plan.payload_angles.vector, sample_time_s=plan.sample_time_s,
                           signing_key=signing_key, plant_signing_key=signing_key,
                           imu_swing=plan.payload_angles.estimated)


def run_lockstep(plan: FlightPlan, scenario, out_dir: Path, autopilot: str | None = None, **kw) -> MissionResult:
    """The whole mission against the plant in this process, in lockstep: deterministic for a
    scenario and seed (tests, benchmarks, campaigns); ``autopilot`` as for
    :func:`lockstep_vehicle`, ``kw`` as for :func:`run_mission`."""
    meta = {"plant": "lockstep", "scenario": scenario, **kw.pop("meta", {})}
    return asyncio.run(run_mission(lockstep_vehicle(plan, scenario, autopilot=autopilot), plan, out_dir, meta=meta,
                                   **kw))
