"""Regenerates the README's images in docs/: the two report figures and a screenshot of `lerobot-sbr inspect`
in Rerun's web viewer, rendered by a real (headless) browser.

    .venv/bin/lerobot-sbr make-dataset toy-reach --out /tmp/toy --image-size 48 --force
    .venv/bin/lerobot-sbr retrieve --config configs/retrieve/toy_reach.json --root /tmp/toy \\
        --output-root /tmp/toy_sbr --force --no-progress
    .venv/bin/python scripts/readme_figures.py /tmp/toy_sbr

The screenshot needs Chromium (Debian: ``apt-get install -y chromium``). The recording is served by the venv's
``rerun --serve-web``; Chromium loads the wasm viewer with SwiftShader (no GPU needed) and is driven over
the DevTools protocol (aiohttp's websocket client), so the picture is taken once the viewer has drawn, not
after a fixed virtual-time budget (which does not cover compiling the wasm bundle).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import logging
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np

logger = logging.getLogger("readme_figures")

REPO = Path(__file__).resolve().parents[1]
SCREENSHOT = "inspect_web_viewer.png"
WINDOW = (1600, 1000)


def free_port() -> int:
    """A TCP port nobody listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pick_episodes(output_root: Path) -> str:
    """``--episodes`` for the screenshot: one expert episode and the imperfect episode with most retrieved."""
    from lerobot_sbr.datasets.retrieval_output import RetrievalReport

    report = RetrievalReport.load(output_root)
    counts = {int(e): v["retrieved"] for e, v in report["per_source_episode"].items()}
    best = max(counts, key=counts.get)
    return f"{report['expert_episodes'][0]},{best}"


def write_figures(output_root: Path, docs: Path) -> list[Path]:
    """The report figures of ``output_root``, written into ``docs``."""
    from lerobot_sbr.datasets.retrieval_output import RetrievalArrays, RetrievalReport
    from lerobot_sbr.inspection.figures import write_report_figures

    report, arrays = RetrievalReport.load(output_root), RetrievalArrays.load(output_root)
    return write_report_figures(docs, report, arrays)


def save_recording(output_root: Path, episodes: str, rrd: Path) -> None:
    """`lerobot-sbr inspect OUTPUT --episodes ... --save RRD`."""
    from lerobot_sbr.inspection.command import config_from_args
    from lerobot_sbr.inspection.recording import run_inspect

    result = run_inspect(config_from_args([output_root, "--episodes", episodes, "--save", rrd]))
    logger.info("%s", " ".join(result.lines()))


def wait_http(url: str, timeout_s: float) -> None:
    """Waits until ``url`` answers (raises TimeoutError otherwise)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.3)
    raise TimeoutError(f"{url} did not answer within {timeout_s:.0f} s")


async def _capture(debug_port: int, out: Path, settle_s: float) -> None:
    """Waits ``settle_s`` seconds of real time for the viewer to load and draw, then screenshots the page."""
    import aiohttp

    async with aiohttp.ClientSession() as http:
        async with http.get(f"http://127.0.0.1:{debug_port}/json") as r:
            pages = [p for p in await r.json() if p.get("type") == "page"]
        async with http.ws_connect(pages[0]["webSocketDebuggerUrl"], max_msg_size=0) as ws:
            await asyncio.sleep(settle_s)
            await ws.send_json({"id": 1, "method": "Page.captureScreenshot", "params": {"format": "png"}})
            async for msg in ws:
                data = json.loads(msg.data)
                if data.get("id") == 1:
                    out.write_bytes(base64.b64decode(data["result"]["data"]))
                    return


def screenshot(url: str, out: Path, settle_s: float) -> None:
    """Opens ``url`` in headless Chromium (SwiftShader) and writes a screenshot of the window to ``out``."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("Chromium is not installed (Debian: apt-get install -y chromium).")
    debug_port = free_port()
    with tempfile.TemporaryDirectory() as profile:
        browser = subprocess.Popen(
            [
                chromium,
                "--headless=new",
                "--no-sandbox",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                "--hide-scrollbars",
                f"--user-data-dir={profile}",
                f"--window-size={WINDOW[0]},{WINDOW[1]}",
                f"--remote-debugging-port={debug_port}",
                url,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            wait_http(f"http://127.0.0.1:{debug_port}/json/version", 30)
            asyncio.run(asyncio.wait_for(_capture(debug_port, out, settle_s), timeout=settle_s + 60))
        finally:
            browser.terminate()
            browser.wait(timeout=20)


def serve_and_screenshot(rrd: Path, out: Path, settle_s: float) -> None:
    """Serves ``rrd`` with the venv's ``rerun --serve-web`` and screenshots the web viewer."""
    web, grpc = free_port(), free_port()
    rerun = Path(sys.executable).parent / "rerun"
    server = subprocess.Popen(
        [str(rerun), "--serve-web", str(rrd), "--web-viewer-port", str(web), "--port", str(grpc)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_http(f"http://127.0.0.1:{web}/", 30)
        data = urllib.parse.quote(f"rerun+http://localhost:{grpc}/proxy", safe="")
        screenshot(f"http://127.0.0.1:{web}/?url={data}", out, settle_s)
    finally:
        server.terminate()
        server.wait(timeout=20)


def check_image(path: Path) -> None:
    """Fails when a screenshot is blank or still shows the loading page (nearly one colour)."""
    from PIL import Image

    pixels = np.asarray(Image.open(path).convert("L"), dtype=np.float64)
    if pixels.std() < 8.0:
        raise SystemExit(f"{path} looks blank (pixel std {pixels.std():.1f}); raise --settle-s and rerun.")


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("output_root", type=Path, help="A `lerobot-sbr retrieve` output folder.")
    parser.add_argument("--docs", type=Path, default=REPO / "docs", help="Where to write (default docs/).")
    parser.add_argument(
        "--episodes", help="inspect --episodes (default: an expert and the imperfect one retrieving most)."
    )
    parser.add_argument("--settle-s", type=float, default=45.0, help="Seconds to let the viewer draw.")
    parser.add_argument("--no-screenshot", action="store_true", help="Only the two report figures.")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    args.docs.mkdir(parents=True, exist_ok=True)
    for path in write_figures(args.output_root, args.docs):
        logger.info("Wrote %s", path)
    if args.no_screenshot:
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "inspect.rrd"
        save_recording(args.output_root, args.episodes or pick_episodes(args.output_root), rrd)
        out = args.docs / SCREENSHOT
        serve_and_screenshot(rrd, out, args.settle_s)
    check_image(out)
    logger.info("Wrote %s", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
