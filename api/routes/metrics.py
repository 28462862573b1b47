"""``GET /metrics``: the MAVLink link's counters in Prometheus text format.

One :class:`LinkCollector` per app, in the app's own :class:`prometheus_client.CollectorRegistry`
(not the process-wide default, so two apps in one process -- tests -- never collide). It reads
the counters when scraped (:func:`link_counters`), nothing is copied in between:

================================================  ==============================================
metric                                            meaning
================================================  ==============================================
``swarmplan_link_datagrams_total``                datagrams (or stream reads) received
``swarmplan_link_messages_total``                 messages acted on (signed right, admitted)
``swarmplan_link_parse_errors_total``             garbage, truncated frames, bad CRCs
``swarmplan_link_bad_signatures_total{reason}``   unsigned / forged / replayed, dropped
``swarmplan_link_dropped_total{reason}``          not admitted / foreign address / stranger /
                                                  kernel buffer full (Linux SO_RXQ_OVFL)
``swarmplan_vehicle_datagrams_total{sysid}``      from the vehicle's pinned address
``swarmplan_vehicle_messages_total{sysid}``       its messages acted on
``swarmplan_vehicle_parse_errors_total{sysid}``   bad frames from its address
``swarmplan_vehicle_bad_signatures_total{sysid}`` messages with its sysid, bad signature
``swarmplan_vehicle_dropped_total{sysid}``        messages with its sysid from another address
``swarmplan_vehicle_lost_total{sysid}``           gaps in its packet sequence numbers
``swarmplan_link_heartbeat_losses_total``         vehicles declared lost (heartbeat silent)
``swarmplan_link_watch_lag_max_ms``               the link loop's worst lateness (ms)
``swarmplan_link_signing``                        1 when MAVLink 2 signing is on
================================================  ==============================================

It needs the API key, as every read of the swarm does.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from api.deps import ApiKeyDep

__all__ = ["router", "link_counters", "LinkCollector", "registry_of"]

router = APIRouter(tags=["health"])

#: per-vehicle counters: (key in link_counters()["vehicles"][sysid], help)
_VEHICLE = (
    ("datagrams", "datagrams (or stream reads) from the vehicle's pinned address"),
    ("messages", "the vehicle's messages acted on"),
    ("parse_errors", "bad frames (garbage, truncated, bad CRC) from the vehicle's address"),
    ("bad_signatures", "messages with the vehicle's sysid dropped: unsigned, forged or replayed"),
    ("dropped", "messages with the vehicle's sysid dropped for coming from another address"),
    ("lost", "gaps in the vehicle's packet sequence numbers"),
)


def link_counters(fleet: Any) -> dict[str, Any]:
    """The link's counters, for ``/metrics`` and ``/health``:
    ``{"link": {...}, "vehicles": {sysid: {...}}, "signing": bool, "events": [...]}``
    (empty parts for a fleet without a MAVLink link, such as :class:`api.fleet.interface.NullFleet`)."""
    fn = getattr(fleet, "link_counters", None)
    if fn is None:
        return {"link": {}, "vehicles": {}, "signing": False, "events": []}
    out: dict[str, Any] = fn()
    return out


class LinkCollector(Collector):
    """Prometheus view of :func:`link_counters` (read at each scrape).

    :param counters: returns :func:`link_counters`' dict.
    """

    def __init__(self, counters: Callable[[], dict[str, Any]]) -> None:
        self._counters = counters

    def collect(self) -> Iterator[Metric]:
        c = self._counters()
        link: dict[str, int] = c.get("link", {})

        def total(name: str, text: str, value: int) -> CounterMetricFamily:
            return CounterMetricFamily(f"swarmplan_link_{name}", text, value=value)

        yield total(
            "datagrams", "datagrams (or stream reads) received", link.get("rx_datagrams", 0)
        )
        yield total("messages", "messages acted on", link.get("rx_msgs", 0))
        yield total(
            "parse_errors", "garbage, truncated frames and bad CRCs", link.get("bad_packets", 0)
        )
        sig = CounterMetricFamily(
            "swarmplan_link_bad_signatures",
            "messages dropped for their signature",
            labels=["reason"],
        )
        for reason, key in (
            ("unsigned", "unsigned_dropped"),
            ("forged", "forged_dropped"),
            ("replayed", "replayed_dropped"),
        ):
            sig.add_metric([reason], link.get(key, 0))
        yield sig
        dropped = CounterMetricFamily(
            "swarmplan_link_dropped", "messages or datagrams not used", labels=["reason"]
        )
        for reason, key in (
            ("not_admitted", "unknown_sysid_msgs"),
            ("foreign_address", "foreign_address_msgs"),
            ("stranger_datagram", "stranger_datagrams"),
            ("kernel_buffer", "kernel_dropped"),
        ):
            dropped.add_metric([reason], link.get(key, 0))
        yield dropped
        vehicles: dict[int, dict[str, Any]] = c.get("vehicles", {})
        for key, text in _VEHICLE:
            fam = CounterMetricFamily(f"swarmplan_vehicle_{key}", text, labels=["sysid"])
            for sysid in sorted(vehicles):
                fam.add_metric([str(sysid)], vehicles[sysid].get(key, 0))
            yield fam
        yield total(
            "heartbeat_losses",
            "vehicles declared lost for a silent heartbeat",
            link.get("heartbeat_losses", 0),
        )
        yield GaugeMetricFamily(
            "swarmplan_link_watch_lag_max_ms",
            "the latest the link's heartbeat watch ran behind its schedule (ms)",
            value=float(link.get("watch_lag_max_ms", 0)),
        )
        yield GaugeMetricFamily(
            "swarmplan_link_signing",
            "1 when MAVLink 2 signing is on",
            value=1.0 if c.get("signing") else 0.0,
        )


def registry_of(request: Request) -> CollectorRegistry:
    """The app's own registry (made at the first scrape)."""
    app = request.app
    reg: CollectorRegistry | None = getattr(app.state, "metrics_registry", None)
    if reg is None:
        reg = CollectorRegistry(auto_describe=False)
        reg.register(LinkCollector(lambda: link_counters(app.state.control.fleet)))
        app.state.metrics_registry = reg
    return reg


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text"}},
    summary="Link counters (Prometheus text format)",
)
async def metrics(request: Request, _key: ApiKeyDep) -> Response:
    return Response(content=generate_latest(registry_of(request)), media_type=CONTENT_TYPE_LATEST)
