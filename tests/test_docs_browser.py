"""The documentation site in a real browser: built ``--strict``, served on 127.0.0.1, opened in
headless Chromium; every image of the results page (and of the home page) loads, and the results
page's tables render. Keeps a screenshot of the results page at ``docs/assets/screenshot-results.png``.

Slow (builds the whole site, API reference included). Skips without a ``chromium`` binary
(Debian: ``apt-get install -y chromium``) or without mkdocs (the ``docs`` extra).
"""

from __future__ import annotations

import functools
import http.server
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urljoin, urlparse

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SCREENSHOT = ROOT / "docs" / "assets" / "screenshot-results.png"
PLACEHOLDER = "Placeholder: this page is GENERATED"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PROBE_ID = "rmpc-docs-probe"
PROBE = f"""<script>
window.addEventListener("load", function () {{
  var images = Array.prototype.map.call(document.images, function (img) {{
    return {{src: img.currentSrc || img.src, complete: img.complete, width: img.naturalWidth}};
  }});
  var probe = document.createElement("pre");
  probe.id = "{PROBE_ID}";
  probe.textContent = JSON.stringify({{images: images, tables: document.querySelectorAll("article table").length}});
  document.body.appendChild(probe);
}});
</script>"""
"""Injected into the served copy of a page: after ``load``, writes what the browser saw into the DOM."""


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no chromium binary (Debian: apt-get install -y chromium)")


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The site, built with ``mkdocs build --strict`` into a temporary directory."""
    pytest.importorskip("mkdocs", reason="the docs extra: pip install '.[docs]'")
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    build = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert build.returncode == 0, f"mkdocs build --strict failed:\n{build.stdout}\n{build.stderr}"
    return out


@pytest.fixture(scope="module")
def server(site: Path) -> Iterator[str]:
    """The base URL of the site served by ``http.server`` on 127.0.0.1 (a free port)."""

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, format: str, *args: object) -> None:  # the base class names it format
            pass

    handler = functools.partial(Quiet, directory=str(site))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}/"
    finally:
        httpd.shutdown()
        httpd.server_close()


def _probed(site: Path, page: str) -> str:
    """A copy of the built page ``page`` (a path under the site) with the probe, next to it (so its
    relative links are the page's own); return the copy's path. The page itself stays as built."""
    path = site / page
    probe = path.with_name(f"probe-{path.name}")
    html = path.read_text(encoding="utf-8")
    assert "</body>" in html, f"{page} has no body"
    probe.write_text(html.replace("</body>", PROBE + "</body>", 1), encoding="utf-8")
    return probe.relative_to(site).as_posix()


def _chromium_args(browser: str, profile: Path) -> list[str]:
    return [
        browser,
        "--headless=new",
        "--no-sandbox",  # tests may run as root (CI containers)
        "--disable-gpu",
        "--hide-scrollbars",
        "--no-first-run",
        f"--user-data-dir={profile}",
        "--window-size=1280,1600",
        "--virtual-time-budget=10000",
    ]


def _seen(browser: str, url: str, profile: Path) -> dict:
    """What the browser saw on ``url``: the images (src, complete, naturalWidth) and the table count."""
    run = subprocess.run([*_chromium_args(browser, profile), "--dump-dom", url], capture_output=True, text=True, timeout=180)
    match = re.search(rf'<pre id="{PROBE_ID}">(.*?)</pre>', run.stdout, flags=re.DOTALL)
    assert match, f"chromium did not run the page's probe (rc {run.returncode}):\n{run.stderr[-2000:]}"
    text = match.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">").replace("&amp;", "&")
    return json.loads(text)


def _png_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of a PNG file, from its IHDR chunk; raises ``AssertionError`` if it is not one."""
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_SIGNATURE and head[12:16] == b"IHDR", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


def _check_images(seen: dict, base: str, page: str, site: Path) -> None:
    broken = [image["src"] for image in seen["images"] if not image["complete"] or image["width"] <= 0]
    assert not broken, f"{page}: images that did not load in the browser: {broken}"
    for image in seen["images"]:
        src = urljoin(base + page, image["src"])
        if src.startswith(base) and src.lower().endswith(".png"):
            width, height = _png_size(site / urlparse(src).path.lstrip("/"))
            assert width > 0 and height > 0, src


def test_png_check_rejects_what_is_not_a_png(tmp_path):
    fake = tmp_path / "fake.png"
    fake.write_bytes(b"<html>not found</html>" + bytes(8))
    with pytest.raises(AssertionError, match="not a PNG"):
        _png_size(fake)
    assert _png_size(ROOT / "docs" / "assets" / "unexpected.png")[0] > 0


def test_home_page_picture_loads(site, server, tmp_path):
    browser = _chromium()
    seen = _seen(browser, server + _probed(site, "index.html"), tmp_path / "profile")
    assert any(image["src"].endswith("assets/unexpected.png") for image in seen["images"]), seen
    _check_images(seen, server, "index.html", site)


def test_results_page_renders_its_figures_and_tables(site, server, tmp_path):
    browser = _chromium()
    if PLACEHOLDER in (ROOT / "docs" / "results.md").read_text(encoding="utf-8"):
        pytest.skip("docs/results.md is still the placeholder; write it with rmpc-bench docs")
    page = "results/index.html"
    seen = _seen(browser, server + _probed(site, page), tmp_path / "profile")
    assert seen["tables"] > 0, "the results page renders no table"
    assert seen["images"], "the results page shows no figure"
    _check_images(seen, server, page, site)

    shot = tmp_path / "results.png"
    run = subprocess.run(
        [*_chromium_args(browser, tmp_path / "profile-shot"), f"--screenshot={shot}", server + page],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert run.returncode == 0 and shot.exists(), run.stderr[-2000:]
    assert _png_size(shot) == (1280, 1600)
    shutil.copyfile(shot, SCREENSHOT)
