"""A real headless browser for the report's tests: Playwright driving the system's Chromium
(Debian's ``chromium``; ``playwright install`` downloads browsers and cannot work offline)."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

CANDIDATES = ("chromium", "chromium-browser", "google-chrome")


def chromium() -> str:
    """The browser's path (``MIREFINE_CHROMIUM`` or the first of :data:`CANDIDATES` on PATH); the
    test skips, saying why, where there is none, except under ``CI=true``, where it fails."""
    found = os.environ.get("MIREFINE_CHROMIUM") or next(filter(None, map(shutil.which, CANDIDATES)), None)
    why = None
    if found is None:
        why = "no Chromium on this machine (scripts/bootstrap.sh installs Debian's chromium where it runs as root)"
    else:
        try:
            import playwright  # noqa: F401
        except ImportError:
            why = "playwright is not installed (pip install -e '.[test]')"
    if why is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true and the report's browser test cannot run: {why}")
        pytest.skip(why)
    return found


def open_page(index: Path, screenshot: Path, actions=None) -> dict:
    """Load ``index`` from the file system, scroll through it so that every lazy image loads,
    run ``actions(page)`` (its return value is kept), and write a full-page screenshot. Returns
    ``{"errors": console errors and page errors, "requests": every URL asked for, "images": (loaded,
    total), "result": what actions returned, "screenshot": the path}``."""
    from playwright.sync_api import sync_playwright

    out = {"errors": [], "requests": []}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"], headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", lambda m: out["errors"].append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: out["errors"].append(str(e)))
            page.on("request", lambda r: out["requests"].append(r.url))
            page.goto(index.resolve().as_uri())
            page.wait_for_load_state("load")
            height = page.evaluate("document.body.scrollHeight")
            for y in range(0, height + 900, 600):
                page.evaluate(f"window.scrollTo(0, {y})")
                page.wait_for_timeout(30)
            page.wait_for_load_state("networkidle")
            out["images"] = tuple(page.evaluate(
                "[Array.from(document.images).filter(i => i.complete && i.naturalWidth > 0).length, "
                "document.images.length]"))
            out["result"] = actions(page) if actions is not None else None
            page.evaluate("window.scrollTo(0, 0)")
            page.screenshot(path=str(screenshot), full_page=True)
        finally:
            browser.close()
    out["screenshot"] = screenshot
    return out


def not_blank(png: Path) -> bool:
    """The screenshot shows something: many distinct grey levels, not one flat colour."""
    import cv2

    img = cv2.imread(str(png))
    return img is not None and img.shape[0] > 300 and float(img.std()) > 10 and len(np.unique(img[..., 1])) > 50
