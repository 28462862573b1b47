"""The dashboard in headless Chromium (Playwright): the page loads, a mission started from the
page flies, and its vehicles move on the map."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="headless Chromium is not installed at /usr/bin/chromium "
                       "(apt-get install -y chromium chromium-driver)"),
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
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, name="dashboard-server", daemon=True)
    thread.start()
    wait_for("the server", lambda: server.started, timeout_s=20)
    wait_for("3 vehicles", lambda: len(app.state.control.fleet.vehicles()) >= 3, timeout_s=10)
    yield f"http://127.0.0.1:{port}", settings.api_keys[0]
    server.should_exit = True
    thread.join(timeout=15)


def test_dashboard_starts_a_mission_and_vehicles_move(live_server):
    from playwright.sync_api import sync_playwright

    base, key = live_server
    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM), headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"],
        )
        try:
            page = browser.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{base}/#key={key}", timeout=15_000)
            assert "swarmplan" in page.title()
            page.wait_for_selector("#map rect.cell", timeout=10_000)
            assert page.locator("#map rect.cell").count() == 25
            page.wait_for_function("document.querySelectorAll('#map g.uav').length >= 3", timeout=10_000)
            assert page.locator("#vehicles tbody tr").count() == 3
            page.select_option("#planner", "greedy")
            page.click("#start")
            page.wait_for_function("document.querySelector('#mission-state').dataset.state === 'flying'", timeout=15_000)
            assert page.locator("#map rect.strategic").count() == 3
            page.wait_for_function("document.querySelectorAll('#map g.uav').length >= 3", timeout=10_000)
            before = page.eval_on_selector_all("#map g.uav", "els => els.map(e => [e.dataset.x, e.dataset.y])")
            page.wait_for_function(
                """(before) => {
                    const now = [...document.querySelectorAll('#map g.uav')].map(e => [e.dataset.x, e.dataset.y]);
                    return now.some((p, i) => before[i] && (Math.abs(p[0] - before[i][0]) > 5 || Math.abs(p[1] - before[i][1]) > 5));
                }""",
                arg=before, timeout=40_000,
            )
            page.wait_for_function(
                "[...document.querySelectorAll('#map rect.cell')].some(r => Number(r.dataset.visits) > 0)", timeout=40_000)
            page.wait_for_function("document.querySelectorAll('#map polyline.track').length >= 1", timeout=5_000)
            page.wait_for_function("document.querySelectorAll('#events li').length >= 3", timeout=5_000)
            kinds = page.eval_on_selector_all("#events li", "els => els.map(e => e.dataset.kind)")
            assert "flying" in kinds
            if page.locator("#abort").is_enabled():
                page.click("#abort")
                page.wait_for_function("document.querySelector('#mission-state').dataset.state === 'aborted'",
                                       timeout=10_000)
            else:  # a fast machine may have flown it all already
                assert page.locator("#mission-state").get_attribute("data-state") == "completed"
            assert not errors, errors
        finally:
            browser.close()
    time.sleep(0)  # the fixture stops the server
