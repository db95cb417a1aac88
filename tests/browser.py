"""Headless Debian Chromium driven by Playwright for Python: the web view's tests and
bench/bench_fleet.py open pages in it, read what they show and take screenshots. Playwright
downloads no browser here: it launches Debian's ``chromium`` (``executable_path``), which
``chromium_path`` installs when it is missing (apt-get, as root) and says why when that is not
possible."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

from playwright.sync_api import Error as PageError
from playwright.sync_api import Page, sync_playwright

__all__ = ["Browser", "PageError", "chromium_path"]


def chromium_path() -> tuple[str | None, str]:
    """(the chromium binary, "") or (None, why it cannot be had)."""
    found = shutil.which("chromium")
    if found:
        return found, ""
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        return None, "chromium is not installed and apt-get cannot install it here (not root, or no apt-get)"
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}

    def install() -> subprocess.CompletedProcess:
        return subprocess.run(["apt-get", "install", "-y", "-q", "chromium"], capture_output=True, text=True, env=env,
                              timeout=900)

    done = install()
    if done.returncode != 0:  # the package lists may be missing or old
        subprocess.run(["apt-get", "update", "-q"], capture_output=True, env=env, timeout=900)
        done = install()
    if done.returncode == 0 and shutil.which("chromium"):
        return shutil.which("chromium"), ""
    return None, f"apt-get install chromium failed: {(done.stderr.strip().splitlines() or ['?'])[-1]}"


class Browser:
    """One headless Chromium (Debian's, ``binary``) with one page of ``width`` x ``height`` px in
    time zone ``timezone`` (the pages print local times); ``errors`` collects the page's uncaught
    JavaScript errors, which a test asserts empty."""

    def __init__(self, binary: str, width: int = 1400, height: int = 900, timezone: str = "UTC") -> None:
        self.playwright = sync_playwright().start()
        try:
            self.browser = self.playwright.chromium.launch(executable_path=binary, args=["--no-sandbox"])
            self.page: Page = self.browser.new_page(viewport={"width": width, "height": height}, timezone_id=timezone)
        except BaseException:
            self.playwright.stop()
            raise
        self.errors: list[str] = []
        self.page.on("pageerror", lambda error: self.errors.append(str(error)))

    def open(self, url: str) -> None:
        self.page.goto(url, wait_until="load")

    def eval(self, expression: str) -> Any:
        return self.page.evaluate(expression)

    def wait_for(self, expression: str, timeout: float = 20.0) -> Any:
        """Poll ``expression`` until it is truthy; its value (AssertionError on timeout). Polled
        from here: Playwright's own wait_for_function evaluates a string in the page, which the
        pages' Content-Security-Policy (no 'unsafe-eval') refuses, as it should."""
        deadline = time.monotonic() + timeout
        while True:
            value = self.eval(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(f"page never had {expression} within {timeout:g} s")
            time.sleep(0.05)

    def screenshot(self, path: Path) -> Path:
        self.page.screenshot(path=str(path))
        return path

    def close(self) -> None:
        try:
            self.browser.close()
        finally:
            self.playwright.stop()
