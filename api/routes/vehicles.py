"""``/vehicles``: every vehicle on the link with position, cell, battery, mode, link health; and
``POST /vehicles/{sysid}/command``: an operator's RTL, land or hold for one vehicle;
``POST /vehicles/{sysid}/recharge``: a battery swap on the ground (the built-in emulator)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Request
from pydantic import BaseModel, ConfigDict, Field

from api.deps import ApiKeyDep, ControlDep, ReadKeyDep
from api.problems import PROBLEM_RESPONSES, problem_doc
from api.schemas import VehiclePublic, VehiclesPublic

router = APIRouter(prefix="/vehicles", tags=["vehicles"], responses=PROBLEM_RESPONSES)


class VehicleCommand(BaseModel):
    """One operator command."""

    model_config = ConfigDict(extra="forbid")

    action: Literal["rtl", "land", "hold"] = Field(
        description="rtl: return to launch; land: land where it is; hold: stop and hover "
        "(PX4 AUTO.LOITER, ArduCopter LOITER)"
    )


class VehicleCommandPublic(BaseModel):
    """The vehicle's answer (its COMMAND_ACK)."""

    sysid: int
    action: str
    accepted: bool = Field(description="the COMMAND_ACK said ACCEPTED")
    result: str = Field(description="MAV_RESULT name of the COMMAND_ACK: ACCEPTED, DENIED, ...")
    detail: str = Field(description="what happened, for a person")
    mission_id: str | None = Field(
        description="the flying mission the vehicle belonged to (it leaves its swarm once accepted)"
    )


@router.get("", response_model=VehiclesPublic, operation_id="list_vehicles")
async def list_vehicles(request: Request, _key: ReadKeyDep) -> VehiclesPublic:
    control = request.app.state.control  # not a dependency (FastAPI's cost is per dependency)
    views = sorted(control.fleet.vehicles().values(), key=lambda v: v.sysid)
    data = [VehiclePublic(**control.vehicle_public(v)) for v in views]
    return VehiclesPublic(data=data, count=len(data))


@router.post(
    "/{sysid}/command",
    response_model=VehicleCommandPublic,
    operation_id="command_vehicle",
    responses={
        501: problem_doc(501, "the link cannot send commands (no MAVLink bridge)"),
        504: problem_doc(504, "the vehicle did not acknowledge the command"),
    },
)
async def command_vehicle(
    control: ControlDep,
    body: VehicleCommand,
    sysid: Annotated[int, Path(ge=1, le=255, description="the vehicle's MAVLink sysid")],
    _key: ApiKeyDep,
) -> VehicleCommandPublic:
    """Send RTL, land or hold to one vehicle and answer its COMMAND_ACK (``accepted`` false
    with the MAV_RESULT when it refused; 504 when it did not answer). A vehicle of the flying
    mission that accepts leaves the swarm: its targets are replanned for the others, and the
    service no longer commands it (it is followed down after rtl/land, left to the operator
    after hold; aborting the mission still brings a held vehicle home)."""
    out = await control.command_vehicle(sysid, body.action)
    return VehicleCommandPublic(**out)


class RechargePublic(BaseModel):
    """A battery swap done."""

    sysid: int
    battery_before: float = Field(description="the share of the battery left before the swap")
    battery_now: float = Field(description="the share after it (1: a full pack)")


@router.post(
    "/{sysid}/recharge",
    response_model=RechargePublic,
    operation_id="recharge_vehicle",
    responses={
        409: problem_doc(409, "not the built-in emulator, or the vehicle is armed or airborne"),
    },
)
async def recharge_vehicle(
    control: ControlDep,
    sysid: Annotated[int, Path(ge=1, le=255, description="the vehicle's MAVLink sysid")],
    _key: ApiKeyDep,
) -> RechargePublic:
    """Swap an emulated vehicle's battery for a full one, on the ground and disarmed: the
    operator's action between missions (``serve --recharge-on-land`` does it on every landing).
    A real vehicle's pack is swapped by its crew; the service reads its level."""
    return RechargePublic(**(await control.recharge_vehicle(sysid)))
