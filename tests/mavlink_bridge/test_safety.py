"""Safety before upload: every flown item inside the area's fence plus a margin and near the
vehicle's home, or a typed error naming the item; the fence uploads as a fence mission."""

from __future__ import annotations

import asyncio

import pytest

from mavlink_bridge.errors import UnsafeMissionError
from mavlink_bridge.link import GroundStation
from mavlink_bridge.mission import MavCmd, MissionType, build_mission
from mavlink_bridge.safety import (
    NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    check_mission_safety,
    fence_items,
    mission_safety_problems,
)
from sim.config import Scenario
from sim.geo import GeoOrigin, area_ring_lonlat, local_to_wgs84

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
PLAN = {"grid": [5, 5], "uavs": [{"id": 0, "cells": [[4, 0], [3, 0], [3, 1], [2, 1], [2, 2]]}]}


def _scenario() -> Scenario:
    return Scenario.model_validate(
        {"area": {"origin": {"lat": ORIGIN.lat_deg, "lon": ORIGIN.lon_deg}}}
    )


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_a_mission_of_its_own_area_is_safe(firmware) -> None:
    sc = _scenario()
    items = build_mission(PLAN, 0, origin=ORIGIN, scenario=sc, firmware=firmware)
    home = (ORIGIN.lat_deg, ORIGIN.lon_deg)
    assert mission_safety_problems(items, scenario=sc, home_lat_lon=home, origin=ORIGIN) == []
    check_mission_safety(items, scenario=sc, home_lat_lon=home, origin=ORIGIN)


def test_a_mission_built_for_another_origin_is_refused_naming_every_item() -> None:
    sc = _scenario()
    elsewhere = GeoOrigin(25.3, 51.5, 0.0)  # 4,000 km away: a mission built without --origin
    items = build_mission(PLAN, 0, origin=elsewhere, scenario=sc, firmware="px4")
    with pytest.raises(UnsafeMissionError) as err:
        check_mission_safety(
            items,
            scenario=sc,
            home_lat_lon=(ORIGIN.lat_deg, ORIGIN.lon_deg),
            origin=ORIGIN,
            sysid=1,
        )
    e = err.value
    flown = [it.seq for it in items if it.command in (MavCmd.NAV_TAKEOFF, MavCmd.NAV_WAYPOINT)]
    assert e.item == flown[0] and e.sysid == 1
    fence_lines = [p for p in e.problems if "outside the area's fence" in p]
    home_lines = [p for p in e.problems if "from the vehicle's home" in p]
    assert len(fence_lines) == len(flown) and len(home_lines) == len(flown)
    assert all(
        "km from the vehicle's home" in p and "max_distance_from_home_m 5000" in p
        for p in home_lines
    )


def test_the_margin_and_the_distance_limit_are_the_bounds() -> None:
    sc = _scenario()
    items = build_mission(PLAN, 0, origin=ORIGIN, scenario=sc, firmware="px4")
    # one waypoint moved 30 m and then 80 m west of the area's west edge
    wp = next(it for it in items if it.command == MavCmd.NAV_WAYPOINT)
    for west_m, ok in ((30.0, True), (80.0, False)):
        lat, lon = local_to_wgs84(-west_m, 44.0, origin=ORIGIN)
        moved = [
            it
            if it.seq != wp.seq
            else type(it)(
                **{
                    **_fields(it),
                    "x": int(round(float(lat) * 1e7)),
                    "y": int(round(float(lon) * 1e7)),
                }
            )
            for it in items
        ]
        problems = mission_safety_problems(
            moved, scenario=sc, home_lat_lon=None, origin=ORIGIN, margin_m=50.0
        )
        assert (problems == []) is ok, problems
        if not ok:
            assert problems[0].startswith(f"item {wp.seq}:") and "80 m outside" in problems[0]
    # the home 6 km away: every item is too far at 5 km, none at 10 km
    far_home = tuple(float(v) for v in local_to_wgs84(-6000.0, 0.0, origin=ORIGIN))
    assert mission_safety_problems(items, scenario=sc, home_lat_lon=far_home, origin=ORIGIN)
    assert not mission_safety_problems(
        items, scenario=sc, home_lat_lon=far_home, origin=ORIGIN, max_distance_from_home_m=10_000
    )


def _fields(it) -> dict:
    return {f: getattr(it, f) for f in it.__dataclass_fields__}


def test_a_polygon_area_is_the_fence() -> None:
    # the triangle x + y < 440 m over the grid: the north-east cells lie outside it
    corners = ((0.0, 0.0), (440.0, 0.0), (0.0, 440.0))
    ring = [
        [float(lon), float(lat)]
        for lat, lon in (local_to_wgs84(x, y, origin=ORIGIN) for x, y in corners)
    ]
    sc = Scenario.model_validate(
        {
            "area": {"origin": {"lat": ORIGIN.lat_deg, "lon": ORIGIN.lon_deg}, "polygon": ring},
            "strategic": [{"cell": [4, 0], "demand": 1}],
        }
    )
    assert area_ring_lonlat(sc)[:3] == ring
    # east along the south row, then north: (2, 3) is 62 m and (1, 3) 124 m past the hypotenuse
    route = [[4, 0], [4, 1], [4, 2], [4, 3], [3, 3], [2, 3], [1, 3]]
    items = build_mission(
        {"grid": [5, 5], "uavs": [{"id": 0, "cells": route}]},
        0,
        origin=ORIGIN,
        scenario=sc,
        firmware="px4",
    )
    problems = mission_safety_problems(items, scenario=sc, home_lat_lon=None, origin=ORIGIN)
    wps = [it.seq for it in items if it.command == MavCmd.NAV_WAYPOINT]
    assert [p.split(":")[0] for p in problems] == [f"item {wps[-2]}", f"item {wps[-1]}"], problems
    assert "62 m outside" in problems[0] and "124 m outside" in problems[1]


def test_fence_items_are_an_inclusion_polygon() -> None:
    ring = area_ring_lonlat(_scenario(), ORIGIN)
    items = fence_items(ring)
    assert len(items) == 4  # the rectangle, closing vertex dropped
    assert {it.command for it in items} == {NAV_FENCE_POLYGON_VERTEX_INCLUSION}
    assert {it.param1 for it in items} == {4.0} and {it.mission_type for it in items} == {
        MissionType.FENCE
    }
    assert [it.seq for it in items] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="at least 3"):
        fence_items(ring[:2])


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_the_fence_uploads_as_a_fence_mission_and_downloads_equal(firmware) -> None:
    from sim.emulator import EmulatorSwarm

    items = fence_items(area_ring_lonlat(_scenario(), ORIGIN))

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            async with EmulatorSwarm(
                1,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=(ORIGIN.lat_deg, ORIGIN.lon_deg),
                speedup=10.0,
                firmware=firmware,
                gcs_timeout_s=None,
            ):
                await gs.wait_vehicles(sysids=[1], timeout_s=20)
                await gs.upload_mission(1, items, mission_type=MissionType.FENCE)
                return await gs.download_mission(1, mission_type=MissionType.FENCE)

    back = asyncio.run(asyncio.wait_for(go(), 60))
    assert len(back) == len(items)
    assert all(a.same_as(b) for a, b in zip(items, back, strict=True))
