"""No 5xx from input (issue 12 §4): schemathesis' engine -- the one ``schemathesis run`` drives --
over the whole OpenAPI document of the in-process app, every check on (``--checks all``), the
examples, coverage, fuzzing and stateful phases (the stateful one follows the document's links:
a created mission's id into read, start, abort, plan and export).

What is counted is what the service answered, seen by an ASGI wrapper in front of it, not what the
engine reports: the number of requests (at least :data:`MIN_REQUESTS`), and every answer >= 500
or exception (there must be none).

The planners offered are the fast ones (greedy, lawnmower, the tests' hover): schemathesis
learns planner names from the 422 that lists them, and a run that kept starting ``exact`` (its
own minute of CP-SAT) or loading torch for ``pomo`` would test the machine, not the HTTP layer;
the planners' own bounds are tested with the planners.

One check is told more than the schema says: ``positive_data_acceptance`` takes 422 as a right
answer for the two routes that plan (``POST /missions``, ``POST /missions/preview``), because
their rules across fields cannot be written in JSON Schema (a strategic cell inside the grid, the
size cap cells x slots x UAVs, the planner's names). Every other failure of any check fails the
test, named with the request that caused it.
"""

from __future__ import annotations

import collections
import time
from typing import Any

import pytest

from tests.api.conftest import API_KEY, make_settings

pytestmark = pytest.mark.timeout(900)

#: the run must send at least this many requests (issue 12 §4: >= 2,000 in CI)
MIN_REQUESTS = 2_000
#: hypothesis examples per operation and phase (what makes the run reach MIN_REQUESTS)
MAX_EXAMPLES = 25

_CONFIG = f"""
seed = 12
headers = {{ Authorization = "Bearer {API_KEY}" }}

[checks]
enabled = true

[generation]
max-examples = {{max_examples}}

[phases.stateful]
max-steps = 40

[[operations]]
include-operation-id = ["create_mission", "preview_mission"]
checks.positive_data_acceptance.expected-statuses = ["2XX", "401", "404", "409", "422", "429"]
"""


class _Seen:
    """ASGI wrapper that counts the service's answers and keeps every 5xx and exception."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.statuses: collections.Counter[int] = collections.Counter()
        self.server_errors: list[str] = []
        #: (seconds, request) of the slowest answers, for the failure message
        self.slowest: list[tuple[float, str]] = []

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        what = f"{scope['method']} {scope['path']}?{scope.get('query_string', b'').decode()}"

        async def watch(message: Any) -> None:
            if message["type"] == "http.response.start":
                self.statuses[message["status"]] += 1
                if message["status"] >= 500:
                    self.server_errors.append(f"{message['status']} {what}")
            await send(message)

        body = bytearray()

        async def keep() -> Any:
            message = await receive()
            if message["type"] == "http.request" and len(body) < 400:
                body.extend(message.get("body", b"")[:400])
            return message

        t0 = time.perf_counter()
        try:
            await self.app(scope, keep, watch)
        except Exception as err:  # counted, then raised as the server would
            self.server_errors.append(f"exception {type(err).__name__}: {err} on {what}")
            raise
        finally:
            self.slowest.append((time.perf_counter() - t0, f"{what} {bytes(body)!r}"))
            self.slowest = sorted(self.slowest, reverse=True)[:5]


def _run(app: Any, *, max_examples: int) -> tuple[list[str], float]:
    """Run the engine over ``app``; returns the check failures (one line each) and the time."""
    import schemathesis
    from schemathesis.config import SchemathesisConfig
    from schemathesis.engine import events, from_schema
    from schemathesis.python import asgi

    cfg = SchemathesisConfig.from_str(_CONFIG.replace("{max_examples}", str(max_examples)))
    failures: list[str] = []
    t0 = time.monotonic()
    try:
        schema = schemathesis.openapi.from_asgi("/openapi.json", app, config=cfg)
        for ev in from_schema(schema).execute():
            if isinstance(ev, events.ScenarioFinished):
                for case_id, checks in ev.recorder.checks.items():
                    for c in checks:
                        if c.failure_info is None:
                            continue
                        it = ev.recorder.interactions.get(case_id)
                        req = (
                            f"{it.request.method} {it.request.uri} {(it.request.body or b'')[:300]!r}"
                            if it is not None
                            else "?"
                        )
                        failures.append(
                            f"{ev.phase.value} {ev.label}: {c.name}: "
                            f"{c.failure_info.failure.title} ({req})"
                        )
            elif isinstance(ev, events.NonFatalError):
                failures.append(f"engine error on {ev.label}: {ev.value!r}"[:600])
            elif isinstance(ev, events.FatalError):
                failures.append(f"fatal engine error: {ev.exception!r}"[:600])
    finally:
        asgi.shutdown_lifespans()
    return failures, time.monotonic() - t0


#: the planners the service offers in this test (see the module docstring)
FAST_PLANNERS = ["greedy", "lawnmower", "test-hover"]


def test_no_5xx_and_every_status_documented(tmp_path, monkeypatch):
    """>= 2,000 requests from every phase with every check: no answer >= 500, no exception,
    no check failing (undocumented status, schema-violating body, valid data refused ...)."""
    import planner.base
    from api.fleet.interface import NullFleet
    from api.main import create_app

    monkeypatch.setattr(planner.base, "planner_names", lambda: list(FAST_PLANNERS))
    settings = make_settings(
        f"sqlite:///{tmp_path / 'swarmplan.db'}",
        max_plan_size=3_000,  # the paper's 2,400 fits; larger frames are refused at once
        plan_timeout_s=5.0,
    )
    seen = _Seen(create_app(settings, fleet_factory=lambda _: NullFleet()))
    failures, elapsed_s = _run(seen, max_examples=MAX_EXAMPLES)
    total = sum(seen.statuses.values())
    print(
        f"schemathesis: {total} requests in {elapsed_s:.1f} s: {dict(sorted(seen.statuses.items()))}"
    )
    print("slowest:", *(f"{t:.2f} s {w}" for t, w in seen.slowest), sep="\n  ")
    assert not seen.server_errors, "\n".join(seen.server_errors[:20])
    # one line per distinct failure (the same check on the same route fails the same way)
    distinct = list(dict.fromkeys(f.split(" (", 1)[0] for f in failures))
    assert not failures, "\n".join(
        next(f for f in failures if f.startswith(d)) for d in distinct[:20]
    )
    assert total >= MIN_REQUESTS, f"only {total} requests: {dict(seen.statuses)}"
