"""The service's own pages under its own Content-Security-Policy, in headless Chromium: the
dashboard draws its map and goes live on /ws (the key as a WebSocket subprotocol), and /docs
renders swagger-ui from the vendored copy -- with no CSP violation and no script error.

The page is watched through the DevTools protocol (``page.evaluate``, init scripts), which the
page's CSP does not govern; ``wait_for_function`` with a string would be an ``eval`` in the page,
which the CSP forbids (as it should), so the waits here poll from Python.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
]
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="headless Chromium is not at /usr/bin/chromium"
    ),
]

#: records every CSP violation the page meets (runs before the page's own scripts)
_WATCH = """
window.__csp = [];
document.addEventListener("securitypolicyviolation",
  (e) => window.__csp.push(e.violatedDirective + " " + e.blockedURI));
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def live_server(settings_factory, wait_for):
    import uvicorn

    from api.fleet.interface import NullFleet
    from api.main import create_app

    port = _free_port()
    settings = settings_factory(port=port)
    app = create_app(settings, fleet_factory=lambda _: NullFleet())
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, name="csp-server", daemon=True)
    thread.start()
    wait_for("the server", lambda: server.started, timeout_s=30)
    yield f"http://127.0.0.1:{port}", settings.api_keys[0]
    server.should_exit = True
    thread.join(timeout=15)


def _poll(page, expression: str, *, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while True:
        value = page.evaluate(expression)
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.2)


def test_dashboard_and_docs_work_under_the_csp(live_server):
    from playwright.sync_api import sync_playwright

    base, key = live_server
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.add_init_script(_WATCH)
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on(
                "console",
                lambda m: errors.append(m.text) if "Content Security Policy" in m.text else None,
            )
            r = page.goto(f"{base}/#key={key}", timeout=20_000)
            assert r is not None and "script-src 'self'" in r.headers["content-security-policy"]
            _poll(
                page,
                "document.querySelectorAll('#map path.cell').length >= 25",
                timeout_s=20,
                what="the map's 25 cells",
            )
            # the WebSocket opened with the key as its subprotocol (reads are private)
            _poll(
                page,
                "document.getElementById('link').dataset.state === 'live'",
                timeout_s=15,
                what="/ws live",
            )
            assert page.evaluate("window.swarmplan.frames") >= 1
            assert page.evaluate("window.__csp") == [], page.evaluate("window.__csp")

            page.goto(f"{base}/docs", timeout=20_000)
            _poll(
                page,
                "document.querySelectorAll('.swagger-ui .opblock').length >= 10",
                timeout_s=30,
                what="swagger-ui's operations",
            )
            assert page.evaluate("window.__csp") == [], page.evaluate("window.__csp")
            assert not errors, errors
        finally:
            browser.close()
