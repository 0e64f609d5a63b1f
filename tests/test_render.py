"""``deepweather render``: Cycles (CPU, few samples, small) renders a run's snapshot and a
contact sheet that show the wall; without bpy the command says how to install it."""

import subprocess
import sys

import numpy as np
import pytest


def wall_pixels(png):
    """Fraction of pixels that differ clearly from the image's most common colour."""
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), float) / 255.0
    flat = img.reshape(-1, 3)
    vals, counts = np.unique((flat * 32).astype(int), axis=0, return_counts=True)
    bg = vals[counts.argmax()] / 32
    return float((np.abs(flat - bg).max(1) > 0.08).mean()), img


def test_render_shows_the_wall_and_a_sequence(outputs_run, tmp_path):
    pytest.importorskip("bpy", reason="bpy (deepweather[blender]) is not installed")
    r = subprocess.run(
        [sys.executable, "-m", "deepweather", "render", str(outputs_run), "--frame", "all", "--samples", "4",
         "--size", "96x72", "--sequence", "-o", str(tmp_path)],
        capture_output=True, text=True,
    )
    assert r.returncode == 0, r.stderr
    for step in (0, 10, 20):
        frac, img = wall_pixels(tmp_path / f"{step:06d}.png")
        assert img.shape == (72, 96, 3)
        assert 0.2 < frac < 0.95, f"step {step}: {frac:.0%} of the image is wall"
    frac, img = wall_pixels(tmp_path / "sequence.png")
    assert img.shape[1] > 3 * 96
    assert frac > 0.1


def test_cutaway_hides_a_material(outputs_run, tmp_path):
    """Without the plaster in front, the render sees the bricks behind it (red); with
    --voxels a cutaway is refused (the voxel GLB has no faces between materials)."""
    pytest.importorskip("bpy", reason="bpy (deepweather[blender]) is not installed")
    reds, imgs = [], []
    for hide in ([], ["--hide", "lime_plaster"]):
        out = tmp_path / ("cut" if hide else "full")
        subprocess.run([sys.executable, "-m", "deepweather", "render", str(outputs_run), "--samples", "4", "--size", "96x72",
                        "-o", str(out), *hide], check=True, capture_output=True)
        _, img = wall_pixels(out / "000020.png")
        reds.append(float(((img[..., 0] - img[..., 2]) > 0.15).mean()))
        imgs.append(img)
    assert reds[1] > reds[0] + 0.15, reds
    assert np.abs(imgs[0] - imgs[1]).mean() > 0.03
    r = subprocess.run([sys.executable, "-m", "deepweather", "render", str(outputs_run), "--voxels", "--hide", "lime_plaster"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--voxels" in r.stderr


def test_without_bpy_one_line_says_how_to_install(outputs_run):
    code = ("import sys; sys.modules['bpy'] = None; sys.argv = ['deepweather', 'render', sys.argv[1]];"
            " from deepweather.cli import main; main()")
    r = subprocess.run([sys.executable, "-c", code, str(outputs_run)], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'deepweather[blender]'" in lines[0]
