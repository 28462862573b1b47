"""``GET /vehicles``: every vehicle on the link with position, cell, battery, mode, link health."""

from __future__ import annotations

from fastapi import APIRouter

from api.deps import ControlDep
from api.schemas import VehiclePublic, VehiclesPublic

router = APIRouter(prefix="/vehicles", tags=["vehicles"])


@router.get("", response_model=VehiclesPublic)
async def list_vehicles(control: ControlDep) -> VehiclesPublic:
    views = sorted(control.fleet.vehicles().values(), key=lambda v: v.sysid)
    data = [VehiclePublic(**control.vehicle_public(v)) for v in views]
    return VehiclesPublic(data=data, count=len(data))
