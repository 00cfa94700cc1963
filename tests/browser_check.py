"""Open an HTML page in headless Chromium and report, from the rendered page, what a reader would see broken.

:func:`check_page` loads a copy of the page with a small inline script prepended (the page itself stays
script-free): it records resource load failures and console errors as they happen, and after the load event
the natural size of every image and whether every link resolves (an XMLHttpRequest per link; Chromium allows
``file://`` requests only with ``--allow-file-access-from-files``), then writes the findings as JSON into the DOM,
which ``--dump-dom`` prints. :func:`screenshot` writes a PNG of the page.

    python tests/browser_check.py out/paper/report.html [docs/figures/report.png]

prints the findings and writes the screenshot (default: ``report.png`` beside the page).
"""
from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

#: Debian's package installs ``chromium``; other systems name it differently.
CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: Root (CI containers) needs --no-sandbox; no GPU in a container.
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
         "--disable-extensions", "--allow-file-access-from-files")

PROBE = """<script>
window.__problems = [];
window.addEventListener('error', function (e) {
  var t = e.target;
  if (t && t !== window && (t.src || t.href)) { __problems.push('failed to load ' + (t.src || t.href)); }
  else { __problems.push('error: ' + e.message); }
}, true);
window.addEventListener('unhandledrejection', function (e) { __problems.push('unhandled rejection: ' + e.reason); });
(function () {
  var error = console.error;
  console.error = function () { __problems.push('console.error: ' + Array.prototype.join.call(arguments, ' '));
                                error.apply(console, arguments); };
})();
function __resolves(url) {
  return new Promise(function (done) {
    var request = new XMLHttpRequest();
    request.onload = function () { done(request.status === 0 || (request.status >= 200 && request.status < 300)); };
    request.onerror = function () { done(false); };
    try { request.open('GET', url); request.send(); } catch (e) { done(false); }
  });
}
window.addEventListener('load', async function () {
  var images = Array.prototype.map.call(document.images, function (img) {
    var r = img.getBoundingClientRect();
    return {src: img.getAttribute('src'), width: img.naturalWidth, height: img.naturalHeight, complete: img.complete,
            shown: {x: r.left + window.scrollX + img.clientLeft, y: r.top + window.scrollY + img.clientTop,
                    width: img.clientWidth, height: img.clientHeight}};
  });
  var links = [];
  for (var a of document.querySelectorAll('a[href]')) {
    var href = a.getAttribute('href');
    if (href.charAt(0) === '#') { links.push({href: href, ok: !!document.getElementById(href.slice(1))}); continue; }
    links.push({href: href, ok: await __resolves(a.href)});
  }
  var captions = Array.prototype.map.call(document.querySelectorAll('figure'), function (f) {
    var c = f.querySelector('figcaption'); return c ? c.textContent : '';
  });
  var out = document.createElement('pre');
  out.id = 'browser-check';
  out.textContent = JSON.stringify({images: images, links: links, problems: __problems, captions: captions,
                                    title: document.title,
                                    page: {width: document.documentElement.scrollWidth,
                                           height: document.documentElement.scrollHeight,
                                           viewport: window.innerWidth}});
  document.body.appendChild(out);
});
</script>"""


def find_chromium() -> str | None:
    """Path of a Chromium-family browser, or None."""
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _run(browser: str, arguments, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([browser, *FLAGS, *arguments], capture_output=True, text=True, timeout=timeout)


#: The reader's window: the width every check lays the page out at.
WINDOW_WIDTH = 1280


def check_page(page, browser: str | None = None, timeout: float = 120.0) -> dict:
    """What the rendered ``page`` shows: ``images`` (src, natural width and height, and ``shown``: the box the
    image's pixels occupy on the page, CSS px, at :data:`WINDOW_WIDTH`), ``links`` (href, ok), ``problems`` (load
    failures and console errors), ``captions`` (each figure's caption text), ``page`` (its scroll size and the
    viewport's width)."""
    browser = browser or find_chromium()
    if browser is None:
        raise FileNotFoundError("no chromium found (apt-get install chromium)")
    page = Path(page).resolve()
    probe = page.with_name(f".{page.stem}.browser-check.html")    # beside it: the relative links are the page's
    text = page.read_text()
    probe.write_text(re.sub(r"(<head[^>]*>)", lambda m: m.group(1) + PROBE, text, count=1))
    try:
        result = _run(browser, [f"--window-size={WINDOW_WIDTH},2200", "--virtual-time-budget=20000", "--dump-dom",
                                probe.as_uri()], timeout)
    finally:
        probe.unlink(missing_ok=True)
    found = re.search(r'<pre id="browser-check">(.*?)</pre>', result.stdout, re.S)
    if not found:
        raise RuntimeError(f"chromium rendered no check result (exit {result.returncode}): {result.stderr[-2000:]}")
    import html
    return json.loads(html.unescape(found.group(1)))


def screenshot(page, png, width: int = 1280, height: int = 2200, browser: str | None = None,
               timeout: float = 120.0) -> Path:
    """A PNG of the top ``width x height`` pixels of the rendered ``page``."""
    browser = browser or find_chromium()
    if browser is None:
        raise FileNotFoundError("no chromium found (apt-get install chromium)")
    png = Path(png).resolve()
    result = _run(browser, [f"--window-size={width},{height}", "--virtual-time-budget=10000",
                            f"--screenshot={png}", Path(page).resolve().as_uri()], timeout)
    if not png.exists():
        raise RuntimeError(f"chromium wrote no screenshot (exit {result.returncode}): {result.stderr[-2000:]}")
    return png


def figure_screenshots(page, found: dict, directory, browser: str | None = None, timeout: float = 120.0) -> list:
    """Each image of ``page`` as the reader sees it: one screenshot of the whole page at :data:`WINDOW_WIDTH`,
    cropped to every image's ``shown`` box of :func:`check_page` (``found``); the crops' paths, in page order
    (``directory/figure-K.png``)."""
    from PIL import Image

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    height = int(found["page"]["height"]) + 16
    whole = screenshot(page, directory / "page.png", WINDOW_WIDTH, height, browser, timeout)
    crops = []
    with Image.open(whole) as image:
        for k, entry in enumerate(found["images"]):
            box = entry["shown"]
            # whole pixels inside the box, one more in from each side: at a fractional position the image's 1 px
            # border (#eee) would otherwise fall into the crop's outermost row or column
            left, top = math.ceil(box["x"]) + 1, math.ceil(box["y"]) + 1
            right = math.floor(box["x"] + box["width"]) - 1
            bottom = math.floor(box["y"] + box["height"]) - 1
            crop = image.crop((left, top, right, bottom))
            crops.append(directory / f"figure-{k}.png")
            crop.save(crops[-1])
    return crops


if __name__ == "__main__":  # pragma: no cover
    target = Path(sys.argv[1])
    print(json.dumps(check_page(target), indent=1))
    print(screenshot(target, sys.argv[2] if len(sys.argv) > 2 else target.with_name("report.png")))
