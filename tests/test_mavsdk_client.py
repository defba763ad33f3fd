"""A client we did not write: MAVSDK (the native `mavsdk` binding) flies the plant over UDP."""

import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action.action import ActionAsync
from mavsdk.asyncio.plugins.offboard.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode

from swingdamp.sim.process import SimProcess, free_udp_port


async def first(gen, predicate=lambda v: True, timeout=20.0):
    async def scan():
        async for value in gen:
            if predicate(value):
                return value
    try:
        return await asyncio.wait_for(scan(), timeout)
    finally:
        await gen.aclose()


async def mavsdk_flight(port: int) -> dict:
    seen = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        seen["mode0"] = await first(tel.subscribe_flight_mode())
        seen["armed0"] = await first(tel.subscribe_armed())
        seen["in_air0"] = await first(tel.subscribe_in_air())
        await first(tel.subscribe_health(), lambda h: h.is_armable and h.is_local_position_ok)
        await act.arm()
        assert await first(tel.subscribe_armed(), lambda a: a)
        await act.takeoff()
        assert await first(tel.subscribe_in_air(), lambda a: a)
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, timeout=30.0)
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD)
        await off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        pv = await first(tel.subscribe_position_velocity_ned(), lambda p: p.velocity.north_m_s > 0.95, timeout=20.0)
        seen["v_north"] = pv.velocity.north_m_s
        seen["north_m"] = pv.position.north_m
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await first(tel.subscribe_position_velocity_ned(), lambda p: abs(p.velocity.north_m_s) < 0.1)
        await act.land()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.LAND)
        assert not await first(tel.subscribe_in_air(), lambda a: not a, timeout=40.0)
        assert not await first(tel.subscribe_armed(), lambda a: not a, timeout=20.0)
    return seen


def test_mavsdk_flies_the_plant():
    port = free_udp_port()
    with SimProcess(port, speed=5.0) as sim:
        seen = asyncio.run(mavsdk_flight(port))
        rc, out = sim.stop()
    assert rc == 0, out
    assert seen["mode0"] == FlightMode.HOLD and seen["armed0"] is False and seen["in_air0"] is False
    assert seen["v_north"] == pytest.approx(1.0, abs=0.1) and seen["north_m"] > 0.5
