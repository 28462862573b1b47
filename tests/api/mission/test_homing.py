"""The home keeper on a test clock with a fake fleet: RTL commanded unless the vehicle already
flies home, re-commanded within a bound, followed until landed, handed over when it cannot be."""

from __future__ import annotations

import asyncio

from api.fleet.interface import VehicleView
from api.mission.homing import HomeKeeper, HomeState


class _Fleet:
    def __init__(self) -> None:
        self.rtl: list[int] = []

    async def return_to_launch(self, sysid: int) -> None:
        self.rtl.append(sysid)


def _view(
    sysid: int = 1,
    *,
    mode: str = "mission",
    armed: bool = True,
    in_air: bool = True,
    healthy: bool = True,
    hb_s: float = 0.1,
) -> VehicleView:
    return VehicleView(
        sysid=sysid,
        lat_deg=25.3,
        lon_deg=51.5,
        relative_altitude_m=50.0 if in_air else 0.0,
        battery_fraction=0.5,
        mode=mode,
        armed=armed,
        in_air=in_air,
        last_heartbeat_s=hb_s,
        healthy=healthy,
    )


def _keeper(**kw):
    events: list[tuple[str, str, dict]] = []
    fleet = _Fleet()
    keeper = HomeKeeper(
        fleet=fleet, event=lambda kind, reason="", **d: events.append((kind, reason, d)), **kw
    )
    return keeper, fleet, events


def _step(keeper, views, now_s):
    async def go():
        tasks = []
        changed = keeper.step(views, lambda c: tasks.append(asyncio.ensure_future(c)), now_s=now_s)
        if tasks:
            await asyncio.gather(*tasks)
        return changed

    return asyncio.run(go())


def test_a_hovering_vehicle_is_sent_home_and_followed_until_landed():
    keeper, fleet, events = _keeper(retry_s=3.0)
    keeper.send_home(1, "its work is done", now_s=0.0)
    assert keeper.pending() == [1] and events[-1][0] == "sent_home"
    _step(keeper, {1: _view(mode="mission")}, 0.0)  # hovering in AUTO at the mission's end
    assert fleet.rtl == [1]
    _step(keeper, {1: _view(mode="mission")}, 1.0)  # not yet in RTL: no second command so soon
    assert fleet.rtl == [1]
    _step(keeper, {1: _view(mode="mission")}, 3.5)  # still not: commanded again
    assert fleet.rtl == [1, 1]
    _step(keeper, {1: _view(mode="rtl")}, 10.0)  # flying home: nothing to do
    assert fleet.rtl == [1, 1] and keeper.pending() == [1]
    assert _step(keeper, {1: _view(mode="rtl", armed=False, in_air=False)}, 60.0)
    assert keeper.pending() == [] and keeper.homing[1].state is HomeState.LANDED
    assert events[-1][0] == "landed"


def test_a_vehicle_already_flying_home_is_followed_not_commanded():
    keeper, fleet, _ = _keeper()
    keeper.send_home(2, "it left on a low battery", now_s=0.0)
    _step(keeper, {2: _view(2, mode="rtl")}, 0.0)
    _step(keeper, {2: _view(2, mode="land")}, 30.0)
    assert fleet.rtl == [] and keeper.pending() == [2]


def test_bounded_commands_and_timeout_hand_the_vehicle_over():
    keeper, fleet, events = _keeper(retry_s=1.0, max_commands=2, timeout_s=100.0)
    keeper.send_home(1, "its work is done", now_s=0.0)
    for t in (0.0, 1.5, 3.0, 4.5):
        _step(keeper, {1: _view(mode="hold")}, t)
    assert fleet.rtl == [1, 1] and keeper.homing[1].state is HomeState.HANDED_OVER
    assert events[-1][0] == "handed_over" and keeper.pending() == []
    keeper2, _, events2 = _keeper(timeout_s=100.0)
    keeper2.send_home(3, "its work is done", now_s=0.0)
    _step(keeper2, {3: _view(3, mode="rtl")}, 101.0)
    assert keeper2.homing[3].state is HomeState.HANDED_OVER and "not landed" in events2[-1][1]


def test_a_vehicle_off_the_link_is_handed_over_and_a_retasked_one_forgotten():
    keeper, _, events = _keeper()
    keeper.send_home(1, "its work is done", now_s=0.0)
    keeper.send_home(2, "its work is done", now_s=0.0)
    _step(keeper, {2: _view(2, mode="rtl", healthy=False, hb_s=30.0)}, 1.0)  # 1 gone, 2 silent
    assert keeper.homing[1].state is HomeState.HANDED_OVER
    assert keeper.homing[2].state is HomeState.HANDED_OVER
    assert [e[0] for e in events].count("handed_over") == 2
    keeper.send_home(4, "the new plan has no work for it", now_s=0.0)
    keeper.forget(4)
    assert keeper.pending() == []


def test_an_operator_landing_is_followed_never_commanded():
    """``follow``: the operator told it to land; whatever mode it shows next, the keeper sends
    no RTL, and it is done once on the ground."""
    keeper, fleet, events = _keeper(retry_s=1.0)
    keeper.follow(1, "the operator commanded LAND", now_s=0.0)
    assert keeper.pending() == [1] and events[-1][0] == "followed"
    for t, mode in ((0.0, "land"), (2.0, "hold"), (4.0, "mission"), (8.0, "position")):
        _step(keeper, {1: _view(mode=mode)}, t)
    assert fleet.rtl == []
    assert _step(keeper, {1: _view(mode="land", armed=False, in_air=False)}, 20.0)
    assert keeper.homing[1].state is HomeState.LANDED and events[-1][0] == "landed"


def test_an_operator_command_stops_the_keepers_own():
    """A vehicle the keeper was bringing home: after the operator's land it is only followed;
    after the operator's hold it is handed over. Neither gets another RTL."""
    keeper, fleet, _ = _keeper(retry_s=1.0)
    keeper.send_home(1, "its work is done", now_s=0.0)
    keeper.send_home(2, "its work is done", now_s=0.0)
    _step(keeper, {1: _view(1, mode="mission"), 2: _view(2, mode="mission")}, 0.0)
    assert sorted(fleet.rtl) == [1, 2]
    keeper.follow(1, "the operator commanded LAND")
    keeper.hand_over(2, "the operator holds it")
    for t in (2.0, 4.0, 6.0):
        _step(keeper, {1: _view(1, mode="hold"), 2: _view(2, mode="hold")}, t)
    assert sorted(fleet.rtl) == [1, 2]  # no more
    assert keeper.pending() == [1] and keeper.homing[2].state is HomeState.HANDED_OVER
