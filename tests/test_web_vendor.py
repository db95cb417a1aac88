"""The web view's chart library as shipped: railc_hil/web/static/uPlot.* is the version that
vendor/package-lock.json pins (its banner, and the sha256 scripts/vendor-web recorded beside
it), the server serves it, and the pages load only their own files, never a URL elsewhere."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

from railc_hil.web.server import STATIC, static_file

ROOT = Path(__file__).resolve().parent.parent
LOCK = json.loads((ROOT / "vendor" / "package-lock.json").read_text())
PINNED = json.loads((ROOT / "vendor" / "package.json").read_text())["dependencies"]["uplot"]


def recorded() -> dict[str, str]:
    """uPlot.sha256: sha256sum lines under a comment naming the version."""
    lines = static_file("uPlot.sha256").decode().splitlines()
    assert lines[0] == f"# uPlot {PINNED} (npm ci of vendor/package-lock.json, by scripts/vendor-web)"
    return {name: digest for digest, name in (line.split() for line in lines[1:])}


def test_the_shipped_uplot_is_the_pinned_version_byte_for_byte() -> None:
    locked = LOCK["packages"]["node_modules/uplot"]
    assert locked["version"] == PINNED and locked["integrity"].startswith("sha512-")
    script = static_file("uPlot.iife.min.js")
    assert re.match(rb"/\*! \S+uPlot \(v(\S+)\) \*/", script).group(1).decode() == PINNED
    digests = recorded()
    assert sorted(digests) == ["uPlot.LICENSE", "uPlot.iife.min.js", "uPlot.min.css"]
    for name, digest in digests.items():
        assert hashlib.sha256(static_file(name)).hexdigest() == digest, name
    assert b"MIT License" in static_file("uPlot.LICENSE")


def test_the_pages_load_only_their_own_files() -> None:
    for page in ("index.html", "arm.html"):
        html = static_file(page).decode()
        refs = re.findall(r'(?:src|href)="([^"]*)"', html)
        assert "/static/uPlot.iife.min.js" in refs and "/static/uPlot.min.css" in refs and "/static/charts.js" in refs
        for ref in refs:
            assert ref == "/" or (ref.startswith("/static/") and ref.removeprefix("/static/") in STATIC), (page, ref)
        assert "//" not in html, page
    for name, kind in STATIC.items():
        assert static_file(name), name
        if kind == "text/javascript" and name != "uPlot.iife.min.js":  # ours fetch only this origin's paths
            assert not re.search(r"https?://", static_file(name).decode()), name
