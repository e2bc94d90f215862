"""A real browser renders a recording: ``demflow view --web`` serves rerun's web viewer on
127.0.0.1, Debian's chromium (driven by Playwright, no browser download) loads it, and the
screenshot must show the viewer with the particles, not the loading screen or a blank page.

Deselect with ``-m "not browser"``. Under CI it must run (``.ci/run`` installs chromium).
"""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "mpi"))
from mpirun import write_scene  # noqa: E402
from test_rerun import SCENE  # noqa: E402

pytestmark = pytest.mark.browser
CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run",
         "--enable-unsafe-swiftshader"]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port, timeout=60):
    end = time.time() + timeout
    while time.time() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.3)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


def rank_colour_pixels(png: bytes) -> tuple[int, float]:
    """Pixels of the rank-0 colour (the particles) and the image's colour spread."""
    import io

    from PIL import Image

    from demflow.io.rerun_log import PALETTE

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    near = np.abs(img - PALETTE[0][None, None, :].astype(int)).sum(axis=2) < 60
    return int(near.sum()), float(img.std())


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from click.testing import CliRunner

    from demflow.cli import cli

    tmp = tmp_path_factory.mktemp("browser")
    d = dict(SCENE, output={"rerun": {"every": 50, "points": 400}})
    d.pop("parallel")
    path = write_scene(tmp / "scene.yaml", d)
    res = CliRunner().invoke(cli, ["run", str(path), "--out", str(tmp / "out"), "--quiet"])
    assert res.exit_code == 0, res.output
    return tmp / "out" / "run.rrd"


def has_rerun_viewer() -> bool:
    from demflow.errors import ConfigError
    from demflow.io.rerun_log import rerun_executable

    try:
        rerun_executable()
    except ConfigError:
        return False
    return True


def test_web_viewer_renders_the_recording(recording, tmp_path):
    if not Path(CHROMIUM).exists() or not has_rerun_viewer():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} or the rerun viewer is missing: .ci/run installs them")
        pytest.skip(f"needs {CHROMIUM} (apt-get install chromium) and rerun-sdk")
    playwright = pytest.importorskip("playwright.sync_api")
    from demflow.viewer import web_command, web_url

    web, grpc = free_port(), free_port()
    server = subprocess.Popen(web_command(recording, web, grpc), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, start_new_session=True)
    try:
        wait_port(web)
        wait_port(grpc)
        with playwright.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(web_url(web, grpc), timeout=60_000)
            # the viewer downloads its wasm, connects, and renders; poll until the particles
            # (rank 0's colour) cover enough pixels, for up to 180 s. A screenshot waits for
            # the page's fonts: on a loaded 2-core machine the software-rendered viewer can
            # hold that past the 30 s default, which is a slow page, not a failure: poll on
            best = (0, 0.0)
            png = b""
            deadline = time.time() + 180.0
            while time.time() < deadline:
                page.wait_for_timeout(3000)
                try:
                    png = page.screenshot(timeout=60_000)
                except playwright.TimeoutError:
                    continue
                best = max(best, rank_colour_pixels(png))
                if best[0] > 500:
                    break
            (tmp_path / "viewer.png").write_bytes(png)
            browser.close()
    finally:
        os.killpg(server.pid, 15)
        server.wait(timeout=10)
    pixels, spread = best
    assert spread > 10.0, "the page is blank"
    assert pixels > 500, (f"only {pixels} pixels of the particles' colour: the viewer did not "
                          f"render the recording (screenshot in {tmp_path / 'viewer.png'})")
