"""``deepweather view``: the viser viewer serves a run on 127.0.0.1; in headless Chromium
(Debian's, never a downloaded browser) two slider positions show different geometry."""

import base64
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("viser")
sync_api = pytest.importorskip("playwright.sync_api")

import deepweather as dw  # noqa: E402
from deepweather.viewer import Viewer  # noqa: E402

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


@pytest.fixture
def run_with_cutaway(outputs_run, tmp_path):
    """The small run, with the first snapshot's plaster left out (a cutaway), so that the
    snapshots differ whatever the stages do yet."""
    run = tmp_path / "run"
    shutil.copytree(outputs_run, run)
    sim = dw.Simulation(dw.presets.load("small-wall"))
    sim.export_glb(run / "frames" / "000000.glb", hide=["lime_plaster", "concrete"])
    return run


def image(png_bytes):
    from io import BytesIO

    from PIL import Image

    return np.asarray(Image.open(BytesIO(png_bytes)).convert("RGB"), float) / 255.0


@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed (apt-get install chromium)")
def test_two_slider_positions_show_different_geometry(run_with_cutaway):
    v = Viewer(run_with_cutaway, port=0, prefer_smooth=False)
    try:
        assert v.server.get_host() == "127.0.0.1"
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            page = browser.new_page(viewport={"width": 640, "height": 480})
            page.goto(f"http://127.0.0.1:{v.port}/")
            page.wait_for_selector("canvas", timeout=60_000)
            cdp = page.context.new_cdp_session(page)

            def shot():
                time.sleep(4.0)  # meshes arrive over the websocket, then a few frames
                return image(base64.b64decode(cdp.send("Page.captureScreenshot", {"format": "png"})["data"]))

            last = shot()
            v.slider.value = 0
            first = shot()
            for name, img in (("last", last), ("first", first)):
                from PIL import Image

                Image.fromarray((img * 255).astype(np.uint8)).save(run_with_cutaway / f"view_{name}.png")
            browser.close()
    finally:
        v.stop()
    # The 3-D view is left of the control panel; compare its lower half (no toasts there).
    view = (slice(150, 470), slice(4, 300))
    a, b = last[view], first[view]
    for img in (a, b):
        background = np.median(img[:, :8], axis=(0, 1))  # the left edge: backdrop only
        assert (np.abs(img - background).max(-1) > 0.1).mean() > 0.05, "no geometry in view"
    assert np.abs(a - b).mean() > 0.02, "the two snapshots look the same"
    assert v.current == 0


def test_view_command_errors(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "deepweather", "view", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
