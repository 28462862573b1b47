"""A mission as GeoJSON, KML or a zip bundle for the ground stations: the service's front.

The three functions are pure (no HTTP, no database) and their signatures are stable; the
route ``GET /missions/{id}/export`` and the map's preview both call them. The work is done in
:mod:`mavlink_bridge.bundle` (see there what each file holds); the geometry is
:mod:`sim.geo`'s.

``plan_geojson(scenario, *, origin=None, plan=None, roster=None, name="") -> dict``
    A GeoJSON FeatureCollection (``[lon, lat]``); each feature's ``properties.kind`` is
    ``area`` (Polygon), ``cell`` (Polygon: ``row``, ``col``, ``index``, ``strategic``,
    ``demand``, ``in_area``), ``strategic`` (Point: ``row``, ``col``, ``demand``) or ``route``
    (LineString of cell centres: ``slot``, ``sysid``, ``cells``, ``altitude_m``).
``plan_kml(scenario, *, origin=None, plan=None, roster=None, name="") -> str``
    The same as a KML 2.2 document (folders Area, Cells, Strategic cells, Routes).
``mission_bundle(scenario, *, plan, origin=None, roster=None, firmware="px4", name="") -> bytes``
    A zip: ``manifest.json``, ``qgc/uav-<sysid>.plan`` (``geoFence`` = the area),
    ``mission-planner/uav-<sysid>.waypoints``, ``mission.geojson``, ``mission.kml``,
    ``plan.json``.

Arguments: ``scenario`` a :class:`sim.config.Scenario` (its ``area.polygon`` cuts the grid);
``origin`` the WGS84 SW corner as a :class:`sim.geo.GeoOrigin` or ``(lat, lon[, alt_amsl_m])``,
``None`` for the scenario's ``area.origin`` (or :data:`sim.geo.DEFAULT_ORIGIN`); ``plan`` the
planner's plan JSON (``{"uavs": [{"id": slot, "cells": [[row, col], ...]}, ...]}``), ``None``
for no routes; ``roster`` ``{sysid: slot}`` of the vehicles that fly it (``None``: every
plan UAV, sysid = slot + 1). A plan that does not fit the scenario raises
:class:`mavlink_bridge.errors.PlanJsonError`.
"""

from __future__ import annotations

from enum import StrEnum

from mavlink_bridge.bundle import (
    GEOJSON_MEDIA_TYPE,
    KML_MEDIA_TYPE,
    ZIP_MEDIA_TYPE,
    mission_bundle,
    plan_geojson,
    plan_kml,
)

__all__ = ["ExportFormat", "MEDIA_TYPES", "plan_geojson", "plan_kml", "mission_bundle"]


class ExportFormat(StrEnum):
    GEOJSON = "geojson"  #: cells, area, strategic cells and routes as GeoJSON
    KML = "kml"  #: the same as KML (Google Earth, QGIS, ATAK)
    BUNDLE = "bundle"  #: zip: a .plan and a .waypoints per UAV, the GeoJSON and the KML


#: (media type, file suffix) of each export format
MEDIA_TYPES: dict[ExportFormat, tuple[str, str]] = {
    ExportFormat.GEOJSON: (GEOJSON_MEDIA_TYPE, "geojson"),
    ExportFormat.KML: (KML_MEDIA_TYPE, "kml"),
    ExportFormat.BUNDLE: (ZIP_MEDIA_TYPE, "zip"),
}
