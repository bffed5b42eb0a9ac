"""A real browser for the operator page's tests: Playwright driving Debian's ``chromium``
(no browser download). Skipped, with the reason, where either is missing."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

#: Debian's chromium; ``MRFPOS_CHROMIUM`` names another.
CHROMIUM = os.environ.get("MRFPOS_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def unavailable() -> str | None:
    """Why the browser tests cannot run here, or None."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[dev]')"
    if not Path(CHROMIUM).is_file():
        return "no chromium (Debian: apt install chromium)"
    return None


def screenshot(page, name: str) -> None:
    """Save the page as ``name``.png in ``MRFPOS_SCREENSHOTS`` (make screenshots), if set."""
    folder = os.environ.get("MRFPOS_SCREENSHOTS")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(folder) / f"{name}.png"), full_page=True)


@pytest.fixture(scope="session")
def browser():
    """One headless chromium for the session (skipped without one, failed instead with
    ``MRFPOS_REQUIRE_BROWSER=1``, as CI sets it)."""
    reason = unavailable()
    if reason and os.environ.get("MRFPOS_REQUIRE_BROWSER") == "1":
        pytest.fail(f"{reason} (MRFPOS_REQUIRE_BROWSER=1: the browser tests must run)")
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser):
    """A fresh browser context and page (1280 × 900)."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 900})
    pg = ctx.new_page()
    pg.set_default_timeout(30_000)
    try:
        yield pg
    finally:
        ctx.close()
