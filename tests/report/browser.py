"""Headless Chromium driven over the DevTools protocol (websockets), for checking report pages.

``render(page)`` loads a file in a fresh browser profile and returns what the page did: every
image's natural width, console errors and exceptions, the document's scroll width at the viewport's
width, and a PNG screenshot.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
]


@dataclass(frozen=True)
class Rendered:
    images: list[dict[str, Any]]  # {src_start, natural_width, complete}
    errors: list[str]  # console errors, exceptions, failed loads
    scroll_width: int
    viewport_width: int
    text_length: int
    screenshot: bytes


class _Cdp:
    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def call(self, method: str, timeout: float = 30.0, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        my = self.next_id
        self.ws.send(json.dumps({"id": my, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if msg.get("id") == my:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_for(self, method: str, timeout: float = 30.0) -> dict[str, Any]:
        for e in self.events:
            if e.get("method") == method:
                return e
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            self.events.append(msg)
            if msg.get("method") == method:
                return msg


def _page_ws(port: int, timeout: float = 20.0) -> str:
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            if pages:
                return pages[0]["webSocketDebuggerUrl"]
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("Chromium's DevTools endpoint did not answer")
        time.sleep(0.1)


def render(page: Path, width: int = 390, height: int = 844) -> Rendered:
    """Load ``page`` in headless Chromium at a phone's viewport (``width`` × ``height`` CSS px)."""
    profile = Path(tempfile.mkdtemp(prefix="occlugrasp-chromium-"))
    proc = subprocess.Popen(
        [str(CHROMIUM), *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0", "about:blank"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not (port_file.is_file() and port_file.read_text().strip()):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("Chromium did not start")
            time.sleep(0.05)
        port = int(port_file.read_text().splitlines()[0])
        from websockets.sync.client import connect

        with connect(_page_ws(port), max_size=64 * 2**20, open_timeout=20) as ws:
            cdp = _Cdp(ws)
            for domain in ("Page", "Runtime", "Log", "Network"):
                cdp.call(f"{domain}.enable")
            cdp.call(
                "Emulation.setDeviceMetricsOverride",
                width=width,
                height=height,
                deviceScaleFactor=1,
                mobile=True,
            )
            cdp.call("Page.navigate", url=Path(page).resolve().as_uri())
            cdp.wait_for("Page.loadEventFired")
            expr = (
                "JSON.stringify({images: Array.from(document.images).map(i => ({src_start: i.src.slice(0, 30), "
                "natural_width: i.naturalWidth, complete: i.complete})), scroll_width: "
                "document.documentElement.scrollWidth, viewport_width: window.innerWidth, "
                "text_length: document.body.innerText.length})"
            )
            facts = json.loads(
                cdp.call("Runtime.evaluate", expression=expr, returnByValue=True)["result"]["value"]
            )
            shot = cdp.call("Page.captureScreenshot", format="png", captureBeyondViewport=False)
            errors = []
            for e in cdp.events:
                p = e.get("params", {})
                if e.get("method") == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                    errors.append(
                        "console: " + " ".join(str(a.get("value", a.get("description"))) for a in p["args"])
                    )
                elif e.get("method") == "Runtime.exceptionThrown":
                    errors.append("exception: " + json.dumps(p.get("exceptionDetails", {}))[:300])
                elif e.get("method") == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                    errors.append("log: " + p["entry"].get("text", ""))
                elif e.get("method") == "Network.loadingFailed":
                    errors.append("load failed: " + p.get("errorText", ""))
        return Rendered(
            images=facts["images"],
            errors=errors,
            scroll_width=facts["scroll_width"],
            viewport_width=facts["viewport_width"],
            text_length=facts["text_length"],
            screenshot=base64.b64decode(shot["data"]),
        )
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        shutil.rmtree(profile, ignore_errors=True)


def available() -> bool:
    return CHROMIUM.is_file() and os.access(CHROMIUM, os.X_OK)
