"""A screenshot of a rerun recording in rerun's web viewer, for the README (docs/figures/rerun-view.png).

    tools/run                                            # writes runs/demo/run.rrd
    .venv/bin/python tools/screenshot_rerun.py           # runs/demo/run.rrd -> docs/figures/rerun-view.png
    .venv/bin/python tools/screenshot_rerun.py RRD --out PNG --raw full.png   # another recording

Compacts a copy of the recording into few chunks (``rerun rrd optimize``), serves it with the
rerun CLI (``rerun --serve-web RRD``: the web viewer over HTTP, the recording over gRPC), opens
the viewer in headless Chromium (Debian: ``apt-get install chromium``) rendering WebGL on the CPU
(SwiftShader, through ANGLE), and takes screenshots over the DevTools protocol until two in a
row are alike: the viewer ingests a few chunks per rendered frame, and on the CPU renderer a
frame of this layout takes seconds, so loading takes minutes. The last one is cropped to the
views (no top bar or time panel) and scaled down with PIL. The viewer shows the first
blueprint a recording holds. Needs the ``websockets`` package (in
the venv: mujoco-studio, a dependency of MuJoCo, requires it).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import io
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, seconds: float) -> str:
    """The body of ``url`` once it answers (polled until ``seconds`` have passed)."""
    end = time.time() + seconds
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                return r.read().decode()
        except OSError:
            if time.time() > end:
                raise SystemExit(f"screenshot_rerun: error: {url} did not answer within {seconds:.0f} s") from None
            time.sleep(0.3)


async def _capture(ws_url: str, page_url: str, width: int, height: int, least_s: float, most_s: float) -> bytes:
    """The page's screenshot once it has settled: two captures in a row alike, after ``least_s``.

    The viewer ingests the recording a few chunks per rendered frame, and under the CPU renderer
    a frame of this layout takes seconds: the recording takes minutes to load, and a capture
    (which waits for the next frame) shows how far it got."""
    import websockets

    async with websockets.connect(ws_url, max_size=2**28) as ws:
        next_id = 0

        async def call(method: str, **params):
            nonlocal next_id
            next_id += 1
            await ws.send(json.dumps({"id": next_id, "method": method, "params": params}))
            while True:  # skip events until our answer
                msg = json.loads(await ws.recv())
                if msg.get("id") == next_id:
                    if "error" in msg:
                        raise SystemExit(f"screenshot_rerun: error: {method}: {msg['error']}")
                    return msg.get("result", {})

        await call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        await call("Page.enable")
        t0 = time.time()
        await call("Page.navigate", url=page_url)
        await asyncio.sleep(least_s)
        last = None
        while True:
            png = base64.b64decode((await call("Page.captureScreenshot", format="png"))["data"])
            pixels = _pixels(png)
            print(f"screenshot_rerun: {time.time() - t0:.0f} s", file=sys.stderr)
            if pixels == last or time.time() - t0 > most_s:
                return png
            last = pixels
            await asyncio.sleep(5)


def _pixels(png: bytes) -> bytes:
    from PIL import Image

    return Image.open(io.BytesIO(png)).convert("RGB").tobytes()


def _stop(proc: subprocess.Popen) -> None:
    """End a process started here and its children (its own process group: the ``rerun``
    script runs the viewer binary as a child, Chromium its renderers)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("rrd", nargs="?", default=str(ROOT / "runs" / "demo" / "run.rrd"), help="the recording")
    p.add_argument("--out", default=str(ROOT / "docs" / "figures" / "rerun-view.png"), help="the PNG to write")
    p.add_argument("--raw", help="also save the uncropped, unscaled screenshot here")
    p.add_argument("--window", default="1600x1000", help="browser window, WxH (default 1600x1000)")
    p.add_argument(
        "--crop",
        default="0,36,1600,972",
        help="box kept of the window, left,top,right,bottom px (default: the views of a 1600x1000 window, "
        "without the top bar and the time panel: obik-run's blueprint collapses the side panels; "
        "'none' keeps all)",
    )
    p.add_argument("--width", type=int, default=1100, help="width of the saved PNG, px (default 1100)")
    p.add_argument("--least", type=float, default=60.0, help="seconds before the first capture (default 60)")
    p.add_argument("--most", type=float, default=900.0, help="seconds after which to take what is there (900)")
    p.add_argument("--chromium", default=shutil.which("chromium") or "chromium", help="the browser binary")
    args = p.parse_args()

    rrd = pathlib.Path(args.rrd)
    if not rrd.is_file():
        print(f"screenshot_rerun: error: {rrd} not found: run tools/run first", file=sys.stderr)
        return 1
    if shutil.which(args.chromium) is None:
        print("screenshot_rerun: error: chromium not found (Debian: apt-get install chromium)", file=sys.stderr)
        return 1
    rerun = pathlib.Path(sys.executable).with_name("rerun")
    w, h = (int(v) for v in args.window.lower().split("x"))
    web, grpc, devtools = _free_port(), _free_port(), _free_port()
    procs: list[subprocess.Popen] = []
    with tempfile.TemporaryDirectory(prefix="obik-screenshot-") as tmp:
        # the same recording in fewer, larger chunks: the web viewer ingests a few per frame
        compact = pathlib.Path(tmp) / "run.rrd"
        subprocess.run(
            [str(rerun), "rrd", "optimize", "--max-size", "512MiB", "--max-rows", "100000", str(rrd)]
            + ["-o", str(compact)],
            check=True,
            stderr=subprocess.DEVNULL,
        )
        try:
            procs.append(
                subprocess.Popen(
                    [str(rerun), "--serve-web", str(compact), "--web-viewer-port", str(web), "--port", str(grpc)],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
            _wait_http(f"http://127.0.0.1:{web}/", 30)
            procs.append(
                subprocess.Popen(
                    [
                        args.chromium,
                        "--headless",
                        "--no-sandbox",
                        "--use-gl=angle",
                        "--use-angle=swiftshader",
                        "--enable-unsafe-swiftshader",
                        "--ignore-gpu-blocklist",
                        f"--window-size={w},{h}",
                        f"--remote-debugging-port={devtools}",
                        f"--user-data-dir={pathlib.Path(tmp) / 'profile'}",
                        "about:blank",
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
            _wait_http(f"http://127.0.0.1:{devtools}/json/version", 30)
            targets = json.loads(_wait_http(f"http://127.0.0.1:{devtools}/json/list", 10))
            page = next(t for t in targets if t["type"] == "page")
            source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
            url = f"http://127.0.0.1:{web}/?url={source}"
            png = asyncio.run(_capture(page["webSocketDebuggerUrl"], url, w, h, args.least, args.most))
        finally:
            for proc in reversed(procs):
                _stop(proc)
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    if args.raw:
        img.save(args.raw)
    if args.crop != "none":
        img = img.crop(tuple(int(v) for v in args.crop.split(",")))
    if img.width > args.width:
        img = img.resize((args.width, round(img.height * args.width / img.width)), Image.LANCZOS)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    img.save(out, optimize=True)
    print(f"wrote {out} ({img.width}x{img.height}, {out.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
