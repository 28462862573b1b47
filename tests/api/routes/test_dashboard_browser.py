"""The dashboard in headless Chromium (Playwright): the page loads, a mission started from the
page with its defaults (the paper's area at home and its three strategic cells) flies, and its
vehicles move on the map; the per-vehicle commands are on the page. (Drawing an area, placing
strategic cells and the preview: tests/api/routes/test_map_browser.py.)"""

from __future__ import annotations

import socket
import threading
import time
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
    thread = threading.Thread(target=server.run, name="dashboard-server", daemon=True)
    thread.start()
    wait_for("the server", lambda: server.started, timeout_s=30)
    wait_for("3 vehicles", lambda: len(app.state.control.fleet.vehicles()) >= 3, timeout_s=20)
    yield f"http://127.0.0.1:{port}", settings.api_keys[0]
    server.should_exit = True
    thread.join(timeout=15)


def test_dashboard_starts_a_mission_and_vehicles_move(live_server):
    from playwright.sync_api import sync_playwright

    base, key = live_server
    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM),
            headless=True,
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
            ],
        )
        try:
            page = browser.new_page(
                bypass_csp=True
            )  # wait_for_function evals; test_csp_browser checks the CSP
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{base}/#key={key}", timeout=15_000)
            assert "swarmplan" in page.title()
            page.wait_for_selector("#map path.cell", timeout=15_000)
            assert page.locator("#map path.cell").count() == 25
            page.wait_for_function(
                "document.querySelectorAll('#map .uav').length >= 3", timeout=20_000
            )
            page.wait_for_function(
                "document.querySelectorAll('#vehicles tbody tr').length === 3", timeout=10_000
            )
            assert (
                page.locator("#vehicles tbody tr button.cmd").count() == 9
            )  # RTL, land, hold each
            page.select_option("#planner", "greedy")
            page.click("#start")
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            page.click("#confirm-ok")
            page.wait_for_function(
                "document.querySelector('#mission-state').dataset.state === 'flying'",
                timeout=30_000,
            )
            assert page.locator("#map path.cell.strategic").count() == 3
            before = page.eval_on_selector_all(
                "#map .uav", "els => els.map(e => [e.dataset.sysid, e.dataset.lat, e.dataset.lon])"
            )
            page.wait_for_function(
                """(before) => {
                    const now = new Map([...document.querySelectorAll('#map .uav')].map(e => [e.dataset.sysid, [e.dataset.lat, e.dataset.lon]]));
                    return before.some(([s, lat, lon]) => now.has(s)
                        && Math.hypot(now.get(s)[0] - lat, now.get(s)[1] - lon) > 5e-5);
                }""",
                arg=before,
                timeout=60_000,
            )
            page.wait_for_function(
                "[...document.querySelectorAll('#map path.cell')].some(r => Number(r.dataset.visits) > 0)",
                timeout=60_000,
            )
            page.wait_for_function(
                "document.querySelectorAll('#map path.track').length >= 1", timeout=5_000
            )
            page.wait_for_function(
                "document.querySelectorAll('#events li').length >= 3", timeout=10_000
            )
            kinds = page.eval_on_selector_all("#events li", "els => els.map(e => e.dataset.kind)")
            assert "flying" in kinds
            # a per-vehicle command from the page: vehicle 3 holds (asked first, answered by its ack)
            page.click('#vehicles tbody tr[data-sysid="3"] button[data-action="hold"]')
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            assert "Vehicle 3" in page.locator("#confirm-text").inner_text()
            page.click("#confirm-ok")
            page.wait_for_function(
                "document.querySelector('#notice').textContent.includes('vehicle 3: hold ACCEPTED')",
                timeout=20_000,
            )
            page.wait_for_function(
                "document.querySelector('#vehicles tbody tr[data-sysid=\"3\"]').dataset.mode === 'hold'",
                timeout=10_000,
            )
            if page.locator("#abort").is_enabled():
                page.click("#abort")
                page.wait_for_selector("#confirm[open]", timeout=5_000)
                page.click("#confirm-ok")
                page.wait_for_function(
                    "document.querySelector('#mission-state').dataset.state === 'aborted'",
                    timeout=20_000,
                )
            else:  # a fast machine may have flown it all already
                assert page.locator("#mission-state").get_attribute("data-state") == "completed"
            assert not errors, errors
        finally:
            browser.close()
    time.sleep(0)  # the fixture stops the server
