"""report/index.html in Debian's headless chromium (`apt-get install -y chromium`; skipped without it): every <img>
has loaded (naturalWidth > 0), the page logs no console error and throws no exception, and a screenshot of its
top is written (to $REPORT_SCREENSHOT if set, else the test's tmp folder). Chromium is driven through its DevTools
protocol over a loopback websocket (websocket-client, in requirements.lock). No pixel is compared."""

from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import subprocess
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from growlib.paths import report_dir

CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class DevTools:
    """One page target of a headless chromium, driven by DevTools protocol commands; events are kept in order."""

    def __init__(self, ws_url: str) -> None:
        import websocket

        self.ws = websocket.create_connection(ws_url, timeout=60, suppress_origin=True)
        self.events: list[dict[str, Any]] = []
        self._id = 0

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """Send `method` and wait for its result (events that arrive meanwhile are kept)."""
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_for(self, method: str, timeout: float = 60) -> dict[str, Any]:
        """The first event `method` (already received or the next one to come)."""
        deadline = time.monotonic() + timeout
        while True:
            for event in self.events:
                if event.get("method") == method:
                    return event
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {method} within {timeout} s")
            self.events.append(json.loads(self.ws.recv()))


@pytest.fixture
def page(tmp_path) -> Iterator[DevTools]:
    """A fresh headless chromium (its own profile in tmp_path, a free loopback port), stopped at the end."""
    port = _free_port()
    proc = subprocess.Popen([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                             "--disable-background-networking", "--disable-component-update", "--disable-sync",
                             "--disable-dev-shm-usage", "--window-size=1280,1600", f"--remote-debugging-port={port}",
                             "--remote-debugging-address=127.0.0.1", "--remote-allow-origins=*",
                             f"--user-data-dir={tmp_path / 'profile'}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline, targets = time.monotonic() + 60, []
        while not targets:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                    targets = [t for t in json.load(r) if t.get("type") == "page"]
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.2)
        tools = DevTools(targets[0]["webSocketDebuggerUrl"])
        yield tools
        tools.ws.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_index_renders_every_image_without_console_errors(page, tmp_path):
    index = report_dir() / "index.html"
    for domain in ("Page", "Runtime", "Log"):
        page.call(f"{domain}.enable")
    page.call("Page.navigate", url=index.resolve().as_uri())
    page.wait_for("Page.loadEventFired")
    images = json.loads(page.call("Runtime.evaluate", returnByValue=True, expression=(
        "JSON.stringify([...document.images].map(i => [i.getAttribute('src'), i.complete, i.naturalWidth]))"))
        ["result"]["value"])
    figures = len(list((report_dir() / "figures").glob("*.png")))
    assert figures and len(images) == figures, f"{len(images)} images on the page, {figures} figures in the report"
    broken = [src for src, complete, width in images if not complete or width == 0]
    assert broken == [], broken
    errors = [e["params"] for e in page.events if e.get("method") == "Runtime.exceptionThrown"
              or (e.get("method") == "Runtime.consoleAPICalled" and e["params"].get("type") == "error")
              or (e.get("method") == "Log.entryAdded" and e["params"]["entry"].get("level") == "error")]
    assert errors == [], errors
    shot = Path(os.environ.get("REPORT_SCREENSHOT", tmp_path / "report_index.png"))
    shot.write_bytes(base64.b64decode(page.call("Page.captureScreenshot", format="png")["data"]))
    assert shot.stat().st_size > 10_000
