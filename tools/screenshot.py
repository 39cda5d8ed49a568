"""Screenshot a web page with headless Chromium, waiting for it to render (Chrome DevTools Protocol).

    python tools/screenshot.py URL OUT.png [--wait 20] [--size 1400x900]

``chromium --screenshot`` shoots as soon as the page's load event fires, which for Rerun's
web viewer is the loading screen (the viewer is a WebAssembly app that then downloads and
compiles itself). This drives the browser over CDP instead: navigate, wait, capture.
WebGL renders headless through SwiftShader; WebGPU does not.
"""

from __future__ import annotations

import argparse
import base64
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if path := shutil.which(name):
            return path
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(url: str, out: str, wait_s: float = 20.0, size=(1400, 900), ready=None) -> bytes:
    """A PNG of ``url`` after ``wait_s`` — or, with ``ready`` (a test of the PNG's bytes), the first
    screenshot, taken once a second, that passes it (the last one if none does by ``wait_s``)."""
    import websocket  # websocket-client

    exe = chromium_path()
    if exe is None:
        raise RuntimeError("chromium is not installed (apt-get install chromium)")
    port = _free_port()
    profile = tempfile.mkdtemp(prefix="ftfosmc-chromium-")
    proc = subprocess.Popen([exe, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                             "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", f"--user-data-dir={profile}",
                             f"--window-size={size[0]},{size[1]}", f"--remote-debugging-port={port}",
                             "--remote-allow-origins=*", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        ws_url = None
        deadline = time.monotonic() + 20
        while ws_url is None and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                    pages = [p for p in json.load(r) if p.get("type") == "page"]
                ws_url = pages[0]["webSocketDebuggerUrl"] if pages else None
            except OSError:
                time.sleep(0.2)
        if ws_url is None:
            raise RuntimeError("chromium's DevTools endpoint did not come up")
        ws = websocket.create_connection(ws_url, timeout=60)
        ids = iter(range(1, 1_000_000))

        def call(method, **params):
            i = next(ids)
            ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                msg = json.loads(ws.recv())
                if msg.get("id") == i:
                    return msg.get("result", {})

        call("Page.enable")
        call("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1, mobile=False)
        call("Page.navigate", url=url)
        if ready is None:
            time.sleep(wait_s)
            png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
        else:
            end = time.monotonic() + wait_s
            while True:
                time.sleep(1.0)
                png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
                if ready(png) or time.monotonic() >= end:
                    break
        ws.close()
    finally:
        proc.kill()
        proc.wait()
        shutil.rmtree(profile, ignore_errors=True)
    with open(out, "wb") as f:
        f.write(png)
    return png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--wait", type=float, default=20.0)
    ap.add_argument("--size", default="1400x900")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    screenshot(args.url, args.out, args.wait, (w, h))
    print("wrote", args.out)


if __name__ == "__main__":
    main()
