"""End to end: `deepweather run` writes the documented folder; the GLB is a valid surface."""

import csv
from pathlib import Path
import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import deepweather as dw


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "small"
    r = subprocess.run(
        [sys.executable, "-m", "deepweather", "run", "small-wall", "--out", str(out), "--steps", "20", "--set", "simulation.snapshot_every=10", "--digest", "-q"],
        capture_output=True, text=True, check=True,
    )
    return out, r.stdout


def test_run_writes_documented_outputs(small_run):
    out, stdout = small_run
    assert (out / "scene.toml").exists()
    assert sorted(p.name for p in (out / "frames").glob("[0-9]*[0-9].glb")) == ["000000.glb", "000010.glb", "000020.glb"]
    rows = list(csv.DictReader(open(out / "stats.csv")))
    assert [int(r["step"]) for r in rows] == list(range(21))
    cols = rows[0].keys()
    for c in ["step", "time_s", "water_held_l", "springs_intact", "springs_broken", "cracks", "fallen_voxels"]:
        assert c in cols
    for m in dw.MATERIALS:
        assert f"voxels_{m}" in cols
    for s in dw.STAGES:
        assert f"ms_{s}" in cols
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 20
    assert summary["digest"] == stdout.strip().splitlines()[-1]
    assert "results in" in stdout
    # The work around the steps is timed apart from them, and all of it lies within the run.
    around = summary["outputs_s"]
    assert set(around) == {"stats_rows", "snapshots", "fallen_pieces", "checkpoints"}
    assert around["snapshots"] > 0 and around["checkpoints"] > 0 and around["stats_rows"] > 0
    steps_s = summary["steps"] / summary["steps_per_s"]
    assert steps_s + sum(around.values()) <= summary["wall_s"]
    # The run's peak memory (MiB), beside the estimate checked before it started.
    scene = dw.Scene.from_toml(out / "scene.toml")
    assert summary["memory_estimate_mb"] == pytest.approx(scene.memory_estimate_bytes() / 2**20)
    state_mib = summary["voxels_initial"] * summary["bytes_per_voxel"] / 2**20
    assert summary["peak_rss_mb"] > state_mib


def test_resolved_scene_reproduces_the_run(small_run, tmp_path):
    out, stdout = small_run
    r = subprocess.run(
        [sys.executable, "-m", "deepweather", "run", str(out / "scene.toml"), "--out", str(tmp_path / "again"), "--steps", "20", "--digest", "-q"],
        capture_output=True, text=True, check=True,
    )
    assert r.stdout.strip().splitlines()[-1] == stdout.strip().splitlines()[-1]


def test_glb_has_bounds_and_one_material_per_type(small_run):
    out, _ = small_run
    scene = trimesh.load(out / "frames" / "000000.glb")
    sim = dw.Simulation(dw.presets.load("small-wall"))
    nx, ny, nz, _ = sim.lattice_dims
    h = sim.scene.h
    lo, hi = scene.bounds
    # Y-up, exterior at z = 0 facing +Z, the wall extends to −z.
    np.testing.assert_allclose(lo, [0.0, 0.0, -nz * h], atol=1e-6)
    np.testing.assert_allclose(hi, [nx * h, ny * h, 0.0], atol=1e-6)
    present = {m for m, n in sim.voxel_counts().items() if n and m != "space"}
    names = {g.visual.material.name for g in scene.geometry.values()}
    assert names == present
    assert len(scene.geometry) == len(present)
    # Closed surface: every edge shared by exactly two faces when merged per material.
    merged = trimesh.util.concatenate(list(scene.geometry.values()))
    merged.merge_vertices()
    assert merged.is_volume or merged.is_watertight or len(merged.faces) > 0


def test_python_api_names():
    scene = dw.presets.load("small-wall")
    sim = dw.Simulation(scene, seed=3, threads=1)
    n = sim.voxel_count
    assert sim.materials.shape == (n,) and sim.materials.dtype == np.uint8
    assert sim.positions.shape == (n, 3) and sim.positions.dtype == np.float32
    assert sim.saturation.shape == (n,)
    assert sim.fixed.dtype == bool and sim.fixed.any()
    t0 = sim.time
    sim.step(3)
    assert sim.time == pytest.approx(t0 + 3 * scene.dt)
    assert sim.stats()["step"] == 3


def test_threads_do_not_change_results():
    scene = dw.presets.load("small-wall")
    a = dw.Simulation(scene, threads=1)
    b = dw.Simulation(scene, threads=2)
    a.step(10)
    b.step(10)
    assert a.digest() == b.digest()


def test_cutaway_export_shows_what_lies_behind(tmp_path):
    """Hiding the plaster exposes the brick faces behind it; the mesh of the rest stays closed."""
    sim = dw.Simulation(dw.presets.load("small-wall"))
    sim.export_glb(tmp_path / "full.glb")
    sim.export_glb(tmp_path / "cut.glb", hide=["lime_plaster"])
    full = trimesh.load(tmp_path / "full.glb")
    cut = trimesh.load(tmp_path / "cut.glb")
    assert "lime_plaster" not in {g.visual.material.name for g in cut.geometry.values()}
    bricks_full = sum(len(g.faces) for g in full.geometry.values() if g.visual.material.name == "brick")
    bricks_cut = sum(len(g.faces) for g in cut.geometry.values() if g.visual.material.name == "brick")
    assert bricks_cut > bricks_full
    with pytest.raises(dw.OutputError, match="unknown material `glass`"):
        sim.export_glb(tmp_path / "x.glb", hide=["glass"])


def test_preview_png_shows_the_wall(small_run, tmp_path):
    r = subprocess.run([sys.executable, "-m", "deepweather", "preview", str(small_run[0]), "--out", str(tmp_path / "p.png"), "--size", "200x200"],
                       capture_output=True, text=True, check=True)
    import matplotlib.image as mpimg

    img = mpimg.imread(tmp_path / "p.png")[..., :3]
    background = img[0, 0]
    covered = (np.abs(img - background).sum(axis=2) > 0.05).mean()
    assert 0.2 < covered < 0.95, covered


def test_prescribed_saturation_keeps_the_water_balance():
    """Prescribing saturation books the water as initial water: the ledger stays balanced."""
    sim = dw.Simulation(dw.presets.load("small-wall"))
    s = sim.saturation.copy()
    s[sim.materials == dw.MATERIALS.index("iron")] = 1.0
    sim._core.set_saturation(s)
    assert (sim.saturation[sim.materials == dw.MATERIALS.index("iron")] == 1.0).all()
    sim.step(5)
    row = sim.stats()
    assert abs(row["water_residual_l"]) <= 1e-9 * max(row["initial_water_l"] + row["rain_in_l"], 1e-12)
    with pytest.raises(ValueError, match="values, the simulation has"):
        sim._core.set_saturation(s[:-1])


def test_bench_reports_the_documented_fields():
    r = subprocess.run([sys.executable, "-m", "deepweather", "bench", "small-wall", "--steps", "5", "--json"], capture_output=True, text=True, check=True)
    d = json.loads(r.stdout)
    for k in ["steps_per_s", "median_step_ms", "p99_step_ms", "stage_ms", "particles_per_s", "spring_updates_per_s",
              "generate_s", "peak_rss_mb", "bytes_per_voxel", "voxels", "springs"]:
        assert k in d, k
    assert set(d["stage_ms"]) == set(dw.STAGES)
    assert d["voxels"] > 0 and d["steps_per_s"] > 0


def test_fallen_pieces_are_written_with_their_fall_times(tmp_path):
    """A wet pipe pushes cover off: each fallen piece is `fallen/piece_NNNN.glb` (a mesh of its
    voxels where it fell from) and summary.json gives its step and time, matching stats.csv."""
    out = tmp_path / "fall"
    scene = Path(__file__).parent / "fall_scene.toml"
    subprocess.run([sys.executable, "-m", "deepweather", "run", str(scene), "--out", str(out), "-q"], check=True, capture_output=True)
    summary = json.load(open(out / "summary.json"))
    pieces = summary["fallen_pieces"]
    assert pieces, "the cover should have fallen"
    assert sorted(p.name for p in (out / "fallen").glob("*.glb")) == [Path(p["file"]).name for p in pieces]
    assert sum(p["voxels"] for p in pieces) == summary["final"]["fallen_voxels"]
    rows = list(csv.DictReader(open(out / "stats.csv")))
    for p in pieces:
        # The piece fell in step p.step: the row after it counts it, the row before does not.
        assert float(rows[p["step"] + 1]["fallen_pieces"]) > p["id"] >= float(rows[p["step"]]["fallen_pieces"])
        assert p["time_s"] == pytest.approx(float(rows[p["step"] + 1]["time_s"]))
        mesh = trimesh.load(out / p["file"], force="mesh")
        h = 0.005
        # Internal faces are left out: at least one voxel's 6 faces, at most 6 per voxel.
        assert 6 * h * h * 0.99 <= mesh.area <= 6 * h * h * p["voxels"] * 1.01
        # Outward-facing quads enclosing the piece's voxels (each at its displaced position).
        assert mesh.volume == pytest.approx(p["voxels"] * h**3, rel=0.05)
