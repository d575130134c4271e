"""MAVSDK-Python 4.x (ctypes wrapper, as a user would use it) against the bridge.

Connect, wait for health, arm, initial setpoint, start offboard, fly set_attitude_rate with
thrust above hover for 3 s and see the altitude rise in MAVSDK's own telemetry, stop, land.
The bridge runs free (not lockstep) at 3x real time on a loopback port.
"""

from __future__ import annotations

import asyncio
import time

import pytest
from sitl_helpers import X500, free_port

from sim_bridge.bridge import Bridge, BridgeConfig

SPEED = 3.0


async def _fly(port: int, hover: float) -> dict[str, float]:
    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.component_type import ComponentType
    from mavsdk.plugins.offboard import AttitudeRate
    from mavsdk.plugins.telemetry import FlightMode

    out: dict[str, float] = {}
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(10.0)
        assert system is not None, "no autopilot discovered"
        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)

        t0 = time.monotonic()
        async for ok in telemetry.subscribe_health_all_ok():
            if ok:
                break
            assert time.monotonic() - t0 < 20.0, "health never ok"
        out["health_wall_s"] = time.monotonic() - t0

        await action.arm()
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        alt0 = (await telemetry.position()).relative_altitude_m
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover + 0.05))
        await asyncio.sleep(3.0)
        alt1 = (await telemetry.position()).relative_altitude_m
        out["alt0"], out["alt1"] = alt0, alt1
        out["mode_in_flight"] = float(await telemetry.flight_mode() == FlightMode.OFFBOARD)
        # Hold the height briefly, then leave offboard actively and land.
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
        await offboard.stop()
        await action.land()
        t0 = time.monotonic()
        while await telemetry.armed():
            assert time.monotonic() - t0 < 40.0, "never disarmed after landing"
            await asyncio.sleep(0.2)
        out["alt_end"] = (await telemetry.position()).relative_altitude_m
    finally:
        m.destroy()
    return out


@pytest.mark.slow
def test_mavsdk_offboard_attitude_rate_climb_and_land():
    port = free_port()
    cfg = BridgeConfig(onboard_port=0, onboard_remote=("127.0.0.1", port), gcs_port=None)
    bridge = Bridge(X500, config=cfg, speed=SPEED)
    hover = bridge.core.autopilot.params["MPC_THR_HOVER"]
    bridge.start()
    try:
        out = asyncio.run(asyncio.wait_for(_fly(port, hover), 90.0))
    finally:
        bridge.stop()
    bridge.check()
    print("\nMAVSDK run:", {k: round(v, 2) for k, v in out.items()})
    assert out["alt1"] - out["alt0"] > 2.0, out
    assert out["mode_in_flight"] == 1.0
    assert abs(out["alt_end"]) < 0.3
