"""A recording as a user sees it: rerun's web viewer in headless Chromium, scrubbed and photographed.

``WebViewer`` serves an .rrd file over HTTP on localhost, starts rerun's web viewer (``rerun --serve-web``)
and opens the file in Debian's Chromium driven by the ``playwright`` package (no browser download:
``scripts/setup-browser.sh`` installs both). ``step(n)`` types n into the viewer's time field, as a user
scrubbing to step n would; ``screenshot()`` returns the page as RGB. ``panels(w, h)`` gives each panel's
content rectangle from the recorder's blueprint shares, so that tests can take pixel statistics inside a
panel. Used by ``tests/test_browser.py`` and ``scripts/recording_screenshots.py``.
"""

from __future__ import annotations

import functools
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from . import recorder as R

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # no GPU here: WebGL on SwiftShader (the viewer says "Software rasterizer")
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]
TOP_BAR, TIME_BAR, TITLE_BAR = 36, 28, 24
"""The viewer's chrome in CSS pixels: the top bar, the collapsed time panel, a view's title bar."""
PLAYING_BLUE = (24, 106, 221)


class BrowserMissing(RuntimeError):
    """Chromium or playwright is not installed."""


def require_browser() -> None:
    if not Path(CHROMIUM).exists():
        raise BrowserMissing(f"{CHROMIUM} not found: run 'bash scripts/setup-browser.sh' (Debian's chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        raise BrowserMissing("the playwright package is missing: run 'bash scripts/setup-browser.sh'") from None


def rerun_binary() -> str:
    """The rerun executable itself (rerun-sdk's ``rerun_cli/rerun``), not the Python wrapper script: a
    signal to the wrapper would leave the viewer's server running."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun", path=str(Path(sys.executable).parent)) or "rerun")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _CORSHandler(SimpleHTTPRequestHandler):
    def __init__(self, *args, served: threading.Event | None = None, **kwargs):
        self.served = served
        super().__init__(*args, **kwargs)

    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def do_GET(self):
        super().do_GET()
        if self.served is not None and self.path.endswith(".rrd"):
            self.served.set()  # the whole file was written to the viewer

    def log_message(self, *args):
        pass


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Two screenshots show the same thing (a blinking cursor aside)."""
    return bool((np.abs(a.astype(np.int16) - b).max(-1) > 30).mean() < 0.001)


def _split(total: float, shares: list[float], gap: float = 2.0) -> list[tuple[float, float]]:
    """(start, end) of each part of a length split by shares, ``gap`` between parts."""
    usable = total - gap * (len(shares) - 1)
    out, x = [], 0.0
    for s in shares:
        w = usable * s / sum(shares)
        out.append((x, x + w))
        x += w + gap
    return out


def panels(width: int, height: int) -> dict[str, tuple[int, int, int, int]]:
    """Each panel's content rectangle (x0, y0, x1, y1) below its title bar, in page pixels, from the
    recorder's layout shares (``viz.recorder.COLUMN_SHARES`` and the rows of each column)."""
    top, bottom = TOP_BAR, height - TIME_BAR
    cols = _split(width, R.COLUMN_SHARES)
    names = [
        (["maps", "visibility", "distance", "mode"], R.MAP_COLUMN_ROWS),
        (["observation", "goal", "attention"], R.IMAGE_COLUMN_ROWS),
        (["episode", "scene", "log"], R.SCENE_COLUMN_ROWS),
    ]
    out = {}
    for (x0, x1), (keys, rows) in zip(cols, names):
        for key, (y0, y1) in zip(keys, _split(bottom - top, rows)):
            out[key] = (int(x0), int(top + y0 + TITLE_BAR), int(x1), int(top + y1))
    x0, y0, x1, y1 = out.pop("maps")
    mid = (x0 + x1) // 2
    out["map"] = (x0, y0, mid - 1, y1)
    out["true_map"] = (mid + 1, y0, x1, y1)
    return out


class WebViewer:
    """``with WebViewer(rrd) as v: v.step(40); img = v.screenshot()``. ``load_timeout`` bounds the wait
    for the recording to load (the viewer plays it to its end as it arrives, then stops)."""

    def __init__(self, rrd: str | Path, width: int = 1600, height: int = 900, load_timeout: float = 180.0):
        self.rrd = Path(rrd).resolve()
        if not self.rrd.is_file():
            raise FileNotFoundError(f"recording '{rrd}' not found")
        self.width, self.height, self.load_timeout = width, height, load_timeout
        self._procs: list = []

    # -------------------------------------------------------------------------------- lifecycle
    def __enter__(self) -> WebViewer:
        require_browser()
        from playwright.sync_api import sync_playwright

        self.served = threading.Event()
        handler = functools.partial(_CORSHandler, directory=str(self.rrd.parent), served=self.served)
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        web_port = _free_port()
        self.server = subprocess.Popen(
            [rerun_binary(), "--serve-web", "--web-viewer-port", str(web_port), "--port", "0"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its own process group: close() ends it and anything it started
        )
        viewer = f"http://127.0.0.1:{web_port}/"
        deadline = time.time() + 60
        while True:  # the web viewer's server is up once it answers
            try:
                urllib.request.urlopen(viewer, timeout=2).read(1)
                break
            except OSError:
                if time.time() > deadline or self.server.poll() is not None:
                    self.close()
                    raise RuntimeError("rerun's web viewer did not start (rerun --serve-web)") from None
                time.sleep(0.3)
        self._pw = sync_playwright().start()
        self.browser = self._pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS)
        self.page = self.browser.new_page(viewport={"width": self.width, "height": self.height})
        src = f"http://127.0.0.1:{self.httpd.server_address[1]}/{urllib.parse.quote(self.rrd.name)}"
        self.url = viewer + "?url=" + urllib.parse.quote(src, safe="")
        self.page.goto(self.url)
        self.loaded_after_s = self._wait_loaded()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for name in ("browser", "_pw"):
            obj = getattr(self, name, None)
            if obj is not None:
                try:
                    obj.close() if name == "browser" else obj.stop()
                except Exception:  # noqa: BLE001 - closing on the way out of an error
                    pass
                setattr(self, name, None)
        if getattr(self, "server", None) is not None:
            for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 5)):
                try:
                    os.killpg(self.server.pid, sig)
                    self.server.wait(wait)
                    break
                except ProcessLookupError:
                    break
                except subprocess.TimeoutExpired:
                    continue
            self.server = None
        if getattr(self, "httpd", None) is not None:
            self.httpd.shutdown()
            self.httpd.server_close()
            self.httpd = None

    # -------------------------------------------------------------------------------- actions
    def screenshot(self, path: str | Path | None = None) -> np.ndarray:
        """The page as RGB (H, W, 3) uint8; also written to ``path`` as PNG if given."""
        import cv2

        buf = self.page.screenshot()
        bgr = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR)
        if path is not None:
            Path(path).write_bytes(buf)
        return bgr[..., ::-1].copy()

    def playing(self) -> bool:
        """Whether the play button is lit (the viewer plays the recording while it loads)."""
        return self._playing(self.screenshot())

    def _playing(self, img: np.ndarray) -> bool:
        px = img[self.height - 14, 16:36].astype(int)
        return bool((np.abs(px - PLAYING_BLUE).sum(-1) < 40).sum() >= 4)

    def _wait_loaded(self) -> float:
        """Until the recording is in: its file served whole, the viewer done playing it as it arrived, and
        the page unchanged over two looks 2 s apart (on a busy machine the viewer can sit idle for seconds
        before it starts, so "not playing" alone is not "loaded")."""
        t0 = time.time()
        time.sleep(5)
        prev = None
        while True:
            img = self.screenshot()
            if self.served.is_set() and not self._playing(img) and prev is not None and _same(img, prev):
                break
            if time.time() - t0 > self.load_timeout:
                raise TimeoutError(f"the recording was still loading after {self.load_timeout:.0f} s")
            prev = img
            time.sleep(2)
        return time.time() - t0

    def step(self, n: int, settle: float = 4.0) -> None:
        """Scrub to step ``n``: type it into the time field at the time panel's right end, as a user would
        (this also pauses playback), then let the viewer draw that step."""
        kb = self.page.keyboard
        self.page.mouse.click(self.width - 70, self.height - 14)
        time.sleep(1.0)
        kb.press("Control+A")
        kb.type(str(int(n)), delay=80)
        kb.press("Enter")
        time.sleep(settle)
