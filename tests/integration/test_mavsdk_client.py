"""MAVSDK 4.1 flies a virtual vehicle over UDP: the bench behaves like an autopilot a real client can fly."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from typing import Any

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry.telemetry import TelemetryAsync
from mavsdk.plugins.mission_raw import MissionItem
from mavsdk.plugins.offboard import VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode

from tests.integration.conftest import Autopilots

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


async def first(gen: AsyncIterator[Any], timeout_s: float = 5.0) -> Any:
    async def take() -> Any:
        async for x in gen:
            return x
        raise AssertionError("stream ended")

    return await asyncio.wait_for(take(), timeout_s)


async def wait_until(gen: AsyncIterator[Any], pred: Any, timeout_s: float) -> Any:
    async def take() -> Any:
        async for x in gen:
            if pred(x):
                return x
        raise AssertionError("stream ended")

    return await asyncio.wait_for(take(), timeout_s)


async def connect(port: int) -> tuple[Mavsdk, Any]:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"udpin://0.0.0.0:{port}")
    system = await m.first_autopilot(timeout_s=10)
    assert system is not None, "MAVSDK discovered no autopilot"
    return m, system


def test_mavsdk_discovers_arms_takes_off_flies_offboard_lands_and_disarms(autopilot: Autopilots) -> None:
    async def scenario() -> None:
        m, s = await connect(autopilot.api_port())
        try:
            tel, act, off = TelemetryAsync(s), ActionAsync(s), OffboardAsync(s)
            pos = await first(tel.subscribe_position())
            assert pos.latitude_deg == pytest.approx(44.7258, abs=0.01)
            assert await first(tel.subscribe_armed()) is False
            batt = await first(tel.subscribe_battery())
            assert batt.remaining_percent > 50
            att = await first(tel.subscribe_attitude_euler())
            assert abs(att.roll_deg) < 5

            await act.set_takeoff_altitude(3.0)
            await act.arm()
            await wait_until(tel.subscribe_armed(), bool, 5)
            await act.takeoff()
            await wait_until(tel.subscribe_in_air(), bool, 10)
            await wait_until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.7, 15)

            await off.set_velocity_ned(VelocityNedYaw(1.0, 0.5, 0.0, 0.0))
            await off.start()
            await wait_until(tel.subscribe_flight_mode(), lambda fm: fm == FlightMode.OFFBOARD, 5)
            await asyncio.sleep(3.0)
            vel = await first(tel.subscribe_position_velocity_ned())
            assert vel.velocity.north_m_s == pytest.approx(1.0, abs=0.2)
            assert vel.velocity.east_m_s == pytest.approx(0.5, abs=0.2)
            await off.stop()

            await act.land()
            await wait_until(tel.subscribe_in_air(), lambda a: not a, 20)
            await wait_until(tel.subscribe_armed(), lambda a: not a, 10)
        finally:
            m.destroy()

    asyncio.run(asyncio.wait_for(scenario(), 90))


def test_mavsdk_uploads_and_downloads_a_mission_and_reads_and_writes_parameters(
    autopilot: Autopilots,
) -> None:
    async def scenario() -> None:
        m, s = await connect(autopilot.api_port())
        try:
            mission, param = MissionRawAsync(s), ParamAsync(s)
            lat0, lon0 = 447258010, -930758660
            items = [
                MissionItem(0, 6, 22, 1, 1, 0.0, 0.0, 0.0, math.nan, lat0, lon0, 3.0, 0),
                MissionItem(1, 6, 16, 0, 1, 0.0, 0.0, 0.0, math.nan, lat0 + 500, lon0, 3.0, 0),
                MissionItem(2, 6, 21, 0, 1, 0.0, 0.0, 0.0, math.nan, lat0 + 500, lon0, 0.0, 0),
            ]
            await mission.upload_mission(items)
            back = await mission.download_mission()
            assert [(i.seq, i.command, i.x, i.y) for i in back] == [
                (i.seq, i.command, i.x, i.y) for i in items
            ]
            await mission.clear_mission()
            # The server answers MISSION_COUNT 0 after a clear (checked byte for byte in the server's tests);
            # MAVSDK 4.1 shows an empty ArduPilot mission as one placeholder waypoint (seq 0, lat/lon 0).
            after = await mission.download_mission()
            assert all(i.command == 16 and i.x == 0 and i.y == 0 for i in after)

            assert await param.get_param_float("GUID_TIMEOUT") == pytest.approx(3.0)
            await param.set_param_float("GUID_TIMEOUT", 2.5)
            assert await param.get_param_float("GUID_TIMEOUT") == pytest.approx(2.5)
            assert await param.get_param_int("FS_GCS_ENABLE") == 5
            every = await param.get_all_params()
            names = {p.name for p in every.float_params} | {p.name for p in every.int_params}
            assert {"GUID_TIMEOUT", "FS_GCS_ENABLE", "WPNAV_SPEED", "SYSID_THISMAV"} <= names
        finally:
            m.destroy()

    asyncio.run(asyncio.wait_for(scenario(), 90))
