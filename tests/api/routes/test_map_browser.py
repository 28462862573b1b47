"""The map dashboard in headless Chromium (Playwright), against the real app and the built-in
emulator: an area drawn on the map (and one uploaded as KML and as GeoJSON), two strategic cells
placed by clicking, a preview of the plan, the mission started and aborted through the
confirmation dialog, and the vehicles seen moving on the map. Screenshots go to the test's
tmp_path."""

from __future__ import annotations

import json
import socket
import threading
import zipfile
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="headless Chromium is not installed at /usr/bin/chromium "
        "(apt-get install -y chromium)",
    ),
]
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def live_server(settings_factory, wait_for):
    import uvicorn

    from api.main import create_app

    port = _free_port()
    settings = settings_factory(emulate=3, emulator_speedup=6.0, port=port, heartbeat_timeout_s=2.0)
    app = create_app(settings)
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, name="map-server", daemon=True)
    thread.start()
    wait_for("the server", lambda: server.started, timeout_s=30)
    wait_for("3 vehicles", lambda: len(app.state.control.fleet.vehicles()) >= 3, timeout_s=20)
    yield f"http://127.0.0.1:{port}", settings.api_keys[0], app
    server.should_exit = True
    thread.join(timeout=20)


def _kml(ring: list[list[float]]) -> str:
    coords = " ".join(f"{lon},{lat},0" for lon, lat in ring)
    return (
        '<?xml version="1.0" encoding="UTF-8"?><kml xmlns="http://www.opengis.net/kml/2.2"><Document>'
        "<Placemark><name>field</name><Polygon><outerBoundaryIs><LinearRing><coordinates>"
        f"{coords}</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark></Document></kml>"
    )


def _positions(page):
    """Each vehicle marker's sysid, lat, lon (from the telemetry it draws) and screen position."""
    return page.eval_on_selector_all(
        "#map .uav",
        """els => els.map(e => { const r = e.getBoundingClientRect();
            return [Number(e.dataset.sysid), Number(e.dataset.lat), Number(e.dataset.lon), r.x, r.y]; })""",
    )


def test_draw_plan_preview_fly_and_abort_from_the_map(live_server, tmp_path):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    base, key, app = live_server
    shots = tmp_path / "screenshots"
    shots.mkdir()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
        try:
            page = browser.new_page(
                viewport={"width": 1400, "height": 900}, bypass_csp=True
            )  # wait_for_function evals; test_csp_browser checks the CSP
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            requests: list[str] = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(f"{base}/#key={key}", timeout=20_000)
            assert "swarmplan" in page.title()
            page.wait_for_selector("#map path.cell", timeout=15_000)
            assert page.locator("#map path.cell").count() == 25
            assert (
                page.locator("#map.no-tiles").count() == 1
            )  # no SWARMPLAN_TILES_URL: plain background
            assert page.locator(".leaflet-control-scale-line").count() == 1
            page.mouse.move(500, 400)
            assert "," in page.locator("#cursor").inner_text()  # the cursor's coordinates
            page.wait_for_function(
                "document.querySelectorAll('#map .uav').length >= 3", timeout=20_000
            )
            planners = page.eval_on_selector_all("#planner option", "os => os.map(o => o.value)")
            assert "greedy" in planners and "pomo" in planners  # the server's list

            # upload: KML (DOMParser) then GeoJSON
            home = app.state.settings.home_lat, app.state.settings.home_lon
            ring = [
                [home[1] + dx, home[0] + dy]
                for dx, dy in (
                    (0.0, 0.0),
                    (0.004, 0.0),
                    (0.0045, 0.0035),
                    (0.0005, 0.004),
                    (0.0, 0.0),
                )
            ]
            (tmp_path / "field.kml").write_text(_kml(ring))
            page.set_input_files("#area-file", str(tmp_path / "field.kml"))
            page.wait_for_selector(
                '#map path.area[data-kind="polygon"][data-corners="4"]', timeout=5_000
            )
            assert "field.kml" in page.locator("#area-info").inner_text()
            gj = {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {},
                        "geometry": {"type": "Polygon", "coordinates": [ring[:3] + [ring[0]]]},
                    }
                ],
            }
            (tmp_path / "tri.geojson").write_text(json.dumps(gj))
            page.set_input_files("#area-file", str(tmp_path / "tri.geojson"))
            page.wait_for_selector(
                '#map path.area[data-kind="polygon"][data-corners="3"]', timeout=5_000
            )
            (tmp_path / "bad.geojson").write_text('{"type": "Point", "coordinates": [1, 2]}')
            page.set_input_files("#area-file", str(tmp_path / "bad.geojson"))
            page.wait_for_function(
                "document.querySelector('#error').textContent.includes('no Polygon')", timeout=5_000
            )

            # draw the area on the map: five corners (the north-west corner cut off), then Finish
            page.click("#clear-area")
            page.click("#draw-area")
            box = page.locator("#map").bounding_box()
            corners = [(0.15, 0.85), (0.85, 0.85), (0.85, 0.15), (0.45, 0.15), (0.15, 0.5)]
            for fx, fy in corners:
                page.mouse.click(box["x"] + fx * box["width"], box["y"] + fy * box["height"])
            assert page.locator("#map path.vertex").count() == 5
            page.click("#finish-area")
            page.wait_for_selector(
                '#map path.area[data-kind="polygon"][data-corners="5"]', timeout=5_000
            )
            draft = page.evaluate("window.swarmplan.draft")
            assert len(draft["polygon"]) == 6 and draft["polygon"][0] == draft["polygon"][-1]
            assert abs(draft["lat"] - home[0]) < 0.01 and abs(draft["lon"] - home[1]) < 0.01
            # the cells whose centre is outside the polygon are no-fly: not strategic on a click
            nofly = page.eval_on_selector_all(
                "#map path.cell.nofly", "els => els.map(e => e.dataset.cell).sort()"
            )
            assert nofly == ["0,0", "0,1", "1,0"]
            page.locator('#map path.cell[data-cell="0,0"]').click()
            # the page answers the click on its own event loop: wait for the message, bounded
            page.wait_for_function(
                "document.querySelector('#error').textContent.includes('no-fly')", timeout=5_000
            )

            # two strategic cells, by clicking (the default ones removed first)
            while page.locator("#strategic-list li button").count():
                page.locator("#strategic-list li button").first.click()
            assert page.locator("#map path.cell.strategic").count() == 0
            page.fill("#demand", "3")
            page.locator('#map path.cell[data-cell="2,2"]').click()
            page.fill("#demand", "2")
            page.locator('#map path.cell[data-cell="3,3"]').click()
            page.wait_for_function(
                "document.querySelectorAll('#map path.cell.strategic').length === 2", timeout=5_000
            )
            assert page.evaluate("window.swarmplan.strategic") == [
                {"cell": [2, 2], "demand": 3},
                {"cell": [3, 3], "demand": 2},
            ]
            assert page.locator('#map .demand-label [data-strategic="2,2"]').inner_text() == "3/3"
            page.select_option("#planner", "greedy")

            # preview: routes and predicted figures, nothing stored
            page.click("#preview")
            page.wait_for_selector("#preview-info:not([hidden])", timeout=60_000)
            page.wait_for_function(
                "document.querySelectorAll('#map path.route').length >= 1", timeout=5_000
            )
            pv = page.evaluate("window.swarmplan.preview")
            assert pv["planner"] == "greedy" and pv["vehicles"] == [1, 2, 3]
            assert (
                0 < pv["demand_satisfaction"] <= 1
                and 0 < pv["coverage"] <= 1
                and pv["energy_j"] > 0
            )
            assert page.locator("#p-energy").inner_text() == f"{pv['energy_j'] / 1000:.1f} kJ"
            assert (
                page.evaluate(
                    "k => fetch('/missions', {headers: {Authorization: 'Bearer ' + k}})"
                    ".then(r => r.json()).then(j => j.count)",
                    key,
                )
                == 0
            )
            # the service cuts the grid as the page did: the same no-fly cells, no route through them
            cells = [
                f["properties"]
                for f in pv["geojson"]["features"]
                if f["properties"]["kind"] == "cell"
            ]
            assert sorted(f"{c['row']},{c['col']}" for c in cells if not c["in_area"]) == nofly
            assert page.locator("#map path.cell.nofly").count() == 3
            routes = [
                f["properties"]["cells"]
                for f in pv["geojson"]["features"]
                if f["properties"]["kind"] == "route"
            ]
            assert routes and not any(f"{r},{c}" in nofly for cells_ in routes for r, c in cells_)
            page.screenshot(path=str(shots / "1-preview.png"))

            # start: the dialog asks first; Cancel flies nothing
            page.click("#start")
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            page.click("#confirm-cancel")
            assert (
                page.evaluate(
                    "k => fetch('/missions', {headers: {Authorization: 'Bearer ' + k}})"
                    ".then(r => r.json()).then(j => j.count)",
                    key,
                )
                == 0
            )
            page.click("#start")
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            assert "Start the mission" in page.locator("#confirm-text").inner_text()
            page.click("#confirm-ok")
            page.wait_for_function(
                "document.querySelector('#mission-state').dataset.state === 'flying'",
                timeout=40_000,
            )
            m = page.evaluate("window.swarmplan.mission")
            assert m["planner"] == "greedy" and sorted(s["cell"] for s in m["strategic"]) == [
                [2, 2],
                [3, 3],
            ]
            assert page.locator("#map path.cell.strategic").count() == 2
            page.wait_for_selector(
                '#map path.area[data-kind="polygon"][data-corners="5"]', timeout=5_000
            )
            page.wait_for_function(
                "document.querySelectorAll('#map path.route').length >= 1", timeout=10_000
            )
            page.wait_for_function(
                "document.querySelectorAll('#map path.cell.nofly').length === 3", timeout=10_000
            )
            assert page.locator("#preview-info").is_hidden()  # the mission's own figures now
            page.wait_for_function(
                "document.querySelector('#m-predicted').textContent.includes('kJ')", timeout=10_000
            )

            # the vehicles move on the map: their telemetry positions and their markers on screen
            before = {p[0]: p for p in _positions(page)}
            page.wait_for_function(
                """(before) => [...document.querySelectorAll('#map .uav')].some(e => {
                    const b = before[e.dataset.sysid]; if (!b) return false;
                    const r = e.getBoundingClientRect();
                    return Math.hypot(r.x - b[3], r.y - b[4]) > 15
                        && Math.hypot(Number(e.dataset.lat) - b[1], Number(e.dataset.lon) - b[2]) > 1e-4; })""",
                arg={str(k): v for k, v in before.items()},
                timeout=60_000,
            )
            page.wait_for_function(
                "document.querySelectorAll('#map path.track').length >= 1", timeout=10_000
            )
            # each marker shows heading (the vehicle's own, from GLOBAL_POSITION_INT), altitude, battery, mode
            page.wait_for_function(
                "[...window.swarmplan.vehicles.values()].some(v => typeof v.heading_deg === 'number')",
                timeout=10_000,
            )
            tag = page.locator('#map .uav[data-sysid="1"] .tag').inner_text()
            assert tag.startswith("#1 ") and " m " in tag and "%" in tag
            assert page.locator('#map .uav[data-heading]:not([data-heading=""])').count() >= 1
            page.screenshot(path=str(shots / "2-flying.png"))
            kinds = page.eval_on_selector_all("#events li", "els => els.map(e => e.dataset.kind)")
            assert "flying" in kinds or "uploading" in kinds

            # abort, confirmed
            if page.locator("#abort").is_enabled():
                page.click("#abort")
                page.wait_for_selector("#confirm[open]", timeout=5_000)
                assert "Abort mission" in page.locator("#confirm-text").inner_text()
                page.click("#confirm-ok")
                page.wait_for_function(
                    "document.querySelector('#mission-state').dataset.state === 'aborted'",
                    timeout=20_000,
                )
                page.wait_for_function(
                    "[...document.querySelectorAll('#events li')].some(e => e.dataset.kind === 'aborted')",
                    timeout=10_000,
                )
            else:  # a fast machine may have flown it all already
                assert page.locator("#mission-state").get_attribute("data-state") == "completed"
            page.screenshot(path=str(shots / "3-aborted.png"))

            # export for QGroundControl from the page: the bundle's .plan per UAV fences the area
            with page.expect_download(timeout=20_000) as dl:
                page.click('#m-export a[data-format="bundle"]')
            bundle = tmp_path / "bundle.zip"
            dl.value.save_as(bundle)
            with zipfile.ZipFile(bundle) as z:
                names = z.namelist()
                plans = sorted(n for n in names if n.endswith(".plan"))
                # one .plan per vehicle of the latest plan: 3, or fewer when a vehicle that was
                # done before the abort was left out of a replan (a loaded machine's timing)
                flown = json.loads(z.read("manifest.json"))["uavs"]
                assert 1 <= len(plans) == len(flown) <= 3, (names, flown)
                assert "mission.geojson" in names and "mission.kml" in names, names
                qgc = json.loads(z.read(plans[0]))
            assert qgc["fileType"] == "Plan" and qgc["geoFence"]["polygons"], qgc["geoFence"]

            # the page reopened shows the last mission (its polygon from the service's export);
            # a click on a cell plans the next one from that mission's area and strategic cells
            page.reload()
            page.wait_for_selector(
                '#map path.area[data-kind="polygon"][data-corners="5"]', timeout=15_000
            )
            assert page.evaluate("window.swarmplan.view") == "mission"
            page.wait_for_function(
                "document.querySelectorAll('#map path.cell.strategic').length === 2", timeout=10_000
            )
            # the telemetry loop may redraw the cells under the click (a new SVG path): retry, bounded
            for _ in range(3):
                page.locator('#map path.cell[data-cell="4,4"]').click()
                try:
                    page.wait_for_function("window.swarmplan.view === 'draft'", timeout=3_000)
                    break
                except PlaywrightTimeout:
                    continue
            assert page.evaluate("window.swarmplan.view") == "draft"
            assert page.evaluate("window.swarmplan.strategic.map(s => s.cell)") == [
                [2, 2],
                [3, 3],
                [4, 4],
            ]
            assert len(page.evaluate("window.swarmplan.draft.polygon")) == 6
            assert page.locator("#map path.cell.nofly").count() == 3
            assert not errors, errors
            foreign = [
                u
                for u in requests
                if not u.startswith(base) and not u.startswith(("data:", "blob:"))
            ]
            assert not foreign, foreign  # no CDN, no tiles: nothing leaves the service
            assert not [
                u for u in requests if u.endswith(".png")
            ]  # Leaflet's images are not needed
        finally:
            browser.close()
    assert sorted(p.name for p in shots.iterdir()) == [
        "1-preview.png",
        "2-flying.png",
        "3-aborted.png",
    ]
    assert all(p.stat().st_size > 10_000 for p in shots.iterdir())


def test_tiles_come_from_the_configured_url(settings_factory, wait_for):
    """With SWARMPLAN_TILES_URL the map requests its tiles there (here a path on the service,
    which answers 404: the page still works) and drops the plain background."""
    import re

    import uvicorn
    from playwright.sync_api import sync_playwright

    from api.fleet.interface import NullFleet
    from api.main import create_app

    port = _free_port()
    app = create_app(
        settings_factory(port=port, tiles_url="/tiles/{z}/{x}/{y}.png"),
        fleet_factory=lambda _: NullFleet(),
    )
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, name="tiles-server", daemon=True)
    thread.start()
    try:
        wait_for("the server", lambda: server.started, timeout_s=30)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
            try:
                page = browser.new_page(bypass_csp=True)  # test_csp_browser checks the CSP
                errors: list[str] = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                tiles: list[str] = []
                page.on("request", lambda r: tiles.append(r.url) if "/tiles/" in r.url else None)
                page.goto(
                    f"http://127.0.0.1:{port}/#key={app.state.settings.api_keys[0]}", timeout=20_000
                )
                page.wait_for_selector("#map path.cell", timeout=15_000)
                page.wait_for_function(
                    "document.querySelectorAll('.leaflet-tile').length > 0", timeout=10_000
                )
                assert page.locator("#map.no-tiles").count() == 0
                assert tiles and all(re.search(r"/tiles/\d+/\d+/\d+\.png$", u) for u in tiles), (
                    tiles[:3]
                )
                assert (
                    "tiles: 127.0.0.1" in page.locator(".leaflet-control-attribution").inner_text()
                )
                assert not errors, errors
            finally:
                browser.close()
    finally:
        server.should_exit = True
        thread.join(timeout=20)
