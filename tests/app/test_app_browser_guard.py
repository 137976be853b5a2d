"""The connection checks and notifications in a real headless Chromium: with a token, the printed URL opens the
app (the page's cookie carries the token to the websocket) and the bare address is refused; a failed Save shows a
notification in that tab."""

from __future__ import annotations

import app_browser as ab
import pytest

from calib_app.app.controller import SessionController

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_the_token_url_opens_the_app_and_a_failed_save_is_shown(browser, new_session, oracle) -> None:
    from calib_app.app.server import CalibApp

    session = new_session()
    session.claim()
    app = CalibApp(SessionController.open(session), host="127.0.0.1", port=0, token="tok-123")
    try:
        bare = browser.new_page()
        response = bare.goto(f"http://localhost:{app.port}/")
        assert response.status == 403 and "token" in bare.content()
        bare.close()
        page = ab.open_app(browser, app.url)   # http://localhost:PORT/?token=tok-123
        session.calibration_path.mkdir()       # Save cannot replace a folder
        (session.calibration_path / "x").write_text("x")
        page.get_by_role("button", name="Save", exact=True).click()
        toast = page.get_by_text("Save failed", exact=True)  # the notification's title (the panel says it too)
        toast.wait_for(timeout=60_000)
        assert "calibration.yaml" in toast.locator("..").inner_text()
        assert "save failed" in page.get_by_test_id("floating-panel").inner_text()
        page.close()
    finally:
        app.stop()
