"""Browser fixtures: Debian's chromium, headless, driven by Playwright; a live server per test.

The browser is the system's ``/usr/bin/chromium`` (never a downloaded one). Screenshots go to
``artifacts/screenshots/`` as test artefacts.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from axe_playwright_python.sync_playwright import Axe
from playwright.sync_api import Browser, Page, sync_playwright

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SCREENSHOTS = Path(__file__).resolve().parents[3] / "artifacts" / "screenshots"
#: Turns the robot voice off before any page script runs, so timing never depends on voices.
VOICE_OFF = "try { window.localStorage.setItem('atpomdp.voice', 'off'); } catch (e) {}"


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    """One browser per test module (Playwright's sync API allows one instance at a time)."""
    if not CHROMIUM.is_file():
        pytest.fail(
            f"The browser tests need Debian's chromium at {CHROMIUM} (apt-get install chromium).",
            pytrace=False,
        )
    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(
            executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True
        )
        yield launched
        launched.close()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    context = browser.new_context(viewport={"width": 1280, "height": 860})
    context.add_init_script(VOICE_OFF)
    opened = context.new_page()
    errors: list[str] = []
    opened.on("pageerror", lambda error: errors.append(str(error)))
    opened.on(
        "console", lambda message: errors.append(message.text) if message.type == "error" else None
    )
    yield opened
    context.close()
    assert errors == [], f"the page reported errors: {errors}"


@pytest.fixture
def shoot(request: pytest.FixtureRequest) -> Callable[[Page, str], Path]:
    """Saves a full-page screenshot named after the test and ``name``."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    test = re.sub(r"[^A-Za-z0-9_-]+", "-", request.node.name)

    def save(page: Page, name: str) -> Path:
        path = SCREENSHOTS / f"{test}-{name}.png"
        page.screenshot(path=str(path), full_page=True)
        return path

    return save


@pytest.fixture(scope="session")
def axe() -> Axe:
    return Axe()


@pytest.fixture
def assert_accessible(axe: Axe) -> Callable[[Page, str], None]:
    """Fails on any serious or critical axe-core violation on the page as it is now."""

    def check(page: Page, where: str) -> None:
        results = axe.run(page)
        bad: list[dict[str, Any]] = [
            v for v in results.response["violations"] if v.get("impact") in ("serious", "critical")
        ]
        summary = [(v["id"], v["impact"], [n["target"] for n in v["nodes"]][:3]) for v in bad]
        assert bad == [], f"accessibility violations on {where}: {summary}"

    return check
