"""The bench and its peers (issue #8): work counters, thread-count determinism of the bench
scenario, and that each peer comparison compares the same answer. No timing is asserted:
the bench is the measurement."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import deepweather as dw
from deepweather import _core, peers
from deepweather.bench import bench, prepare, stage_divider_floors_ms, wet_limit_x
from deepweather.simulation import MATERIALS


def test_bench_scenario_is_bit_identical_on_one_and_two_threads():
    """The bench scenario (wet iron: rust grows, plaster cracks) gives the same digest and the
    same work counts on 1 and 2 threads (DESIGN §11: threads change speed, never results)."""
    scene = dw.presets.load("small-wall")
    one = bench(scene, steps=6, threads=1, warmup=2)
    two = bench(scene, steps=6, threads=2, warmup=2)
    assert (one["threads"], two["threads"]) == (1, 2)
    assert one["digest"] == two["digest"]
    assert one["counters"] == two["counters"]


def test_the_wet_fraction_holds_only_that_part_of_the_iron_wet():
    """`--wet F` saturates the iron only below the x that takes the fraction F of its extent,
    and leaves the rest as the water stage made it; less rust then grows and moves, so the
    solver updates fewer voxels than in the whole scenario. F = 1 is the fixed scenario."""
    sim = dw.Simulation(dw.presets.load("small-wall"))
    iron = sim.materials == MATERIALS.index("iron")
    x = sim.positions[iron, 0]
    assert wet_limit_x(sim, 1.0) is None
    limit = wet_limit_x(sim, 0.5)
    assert limit == pytest.approx(x.min() + 0.5 * (x.max() - x.min()))
    before = sim.saturation[iron]
    prepare(sim, limit)
    after = sim.saturation[iron]
    below = x < limit
    assert below.any() and (~below).any()
    assert np.all(after[below] == 1.0)
    assert np.array_equal(after[~below], before[~below]) and np.all(after[~below] < 1.0)
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match=r"wet = .* outside the allowed range \(0, 1\]"):
            wet_limit_x(sim, bad)
    whole = bench(dw.presets.load("small-wall"), steps=3, warmup=2)
    part = bench(dw.presets.load("small-wall"), steps=3, warmup=2, wet=0.3)
    assert (whole["wet"], part["wet"]) == (1.0, 0.3)
    assert 0 < part["counters"]["voxel_updates"] < whole["counters"]["voxel_updates"]


def test_cli_bench_refuses_a_wet_fraction_outside_its_range():
    """`deepweather bench --wet 0` stops before generating, naming the option and its range."""
    r = subprocess.run([sys.executable, "-m", "deepweather", "bench", "small-wall", "--steps", "1", "--wet", "0"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "--wet 0.0: outside the allowed range (0, 1]" in r.stderr, r.stderr


def test_counters_count_the_work_of_each_step():
    """Counters grow with the steps: the solver evaluates up to 18 springs or contacts per voxel
    update (its lattice neighbours; fewer at faces and cracks), the water stage handles
    particles; rates are reported."""
    sim = dw.Simulation(dw.presets.load("small-wall"))
    c0 = sim._core.counters()
    assert set(c0) >= {"spring_updates", "voxel_updates", "sweeps", "particles_processed", "continuum_cell_updates"}
    assert all(v == 0 for v in c0.values())
    sim.step(5)
    c = sim._core.counters()
    assert c["steps"] == 5
    assert c["voxel_updates"] > 0 and 12 * c["voxel_updates"] < c["spring_updates"] <= 18 * c["voxel_updates"]
    assert c["particles_processed"] > 0
    r = bench(dw.presets.load("small-wall"), steps=3, warmup=1)
    assert r["particles_per_s"] > 0 and r["spring_updates_per_s"] > 0
    assert r["spring_updates_per_s"] >= r["spring_updates_per_s_of_step"]


def test_numpy_continuum_scheme_matches_the_core_water_stage():
    """One diffusion-mode water step of the core and the numpy scheme of peers.py from the
    same inputs agree cell by cell to the f32 rounding of the stored saturation (θ_r = (s·θ_s −
    θ_i)/Δθ, s has a 6e-8 relative ulp and θ_s/Δθ ≈ 1: 1e-6 is ten times that), with several
    substeps (dt = 60 s) and the same run-off. The core writes back with error diffusion,
    starting from the rounding carry of the step before (≪ one ulp of a voxel per voxel, all of
    it in flight): that carry lands in the first cell that changes, so it is taken out there."""
    scene = dw.presets.load("small-wall", [("simulation.transport", "diffusion"), ("simulation.dt", "60")])
    sim = dw.Simulation(scene)
    sim.step(4)
    inp = sim._core.continuum_inputs()
    res = peers.continuum_step_numpy(inp)
    assert res["substeps"] > 1
    before = sim.stats()
    sim._core.run_stage("water")
    after = sim.stats()
    diff = peers.theta_r_of(sim, inp) - res["theta_r"]
    cm = np.asarray(inp["cell_mat"])
    first = np.nonzero((cm != 255) & (res["theta_r"] != np.asarray(inp["theta_r"])))[0][0]
    m = cm[first]
    diff[first] -= before["in_flight_l"] / (inp["delta_theta"][m] * inp["h"] ** 3 * 1000.0)
    np.testing.assert_allclose(diff, 0.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(after["runoff_l"] - before["runoff_l"], res["offered_l"] - res["accepted_l"], rtol=1e-9, atol=1e-15)


def _sphere(n: int, r: float) -> np.ndarray:
    c = (n - 1) / 2
    i, j, k = np.meshgrid(*(np.arange(n),) * 3, indexing="ij")
    return (r - np.sqrt((i - c) ** 2 + (j - c) ** 2 + (k - c) ** 2)).astype(np.float32)


def test_marching_cubes_sphere_matches_skimage_and_geometry():
    """A sphere of radius 15 cells: the core's surface is closed (every edge in two faces),
    its area and volume are within 1 % of 4πr² and 4/3·πr³ and within 0.1 % of
    scikit-image's, with the same vertices (one per cut edge in both)."""
    measure = pytest.importorskip("skimage.measure")
    vol = _sphere(40, 15.0)
    v, f = _core.marching_cubes(vol, 0.0)
    v2, f2, _, _ = measure.marching_cubes(vol, 0.0, method="lewiner")
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()

    def area_volume(v, f):
        t = v[f].astype(np.float64)
        a = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()
        vol = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6
        return a, vol

    a, V = area_volume(v, f)
    a2, V2 = area_volume(v2, f2)
    np.testing.assert_allclose(a, 4 * np.pi * 15.0**2, rtol=0.01)
    np.testing.assert_allclose(V, 4 / 3 * np.pi * 15.0**3, rtol=0.01)
    np.testing.assert_allclose(a, a2, rtol=1e-3)
    np.testing.assert_allclose(V, abs(V2), rtol=1e-3)  # skimage winds the other way
    assert len(v) == len(v2)
    np.testing.assert_allclose(np.sort(v, axis=0), np.sort(v2, axis=0), atol=1e-4)


def test_connected_components_partition_matches_cc3d():
    """On the small wall's material grid and on a random multi-label grid, the core's
    components are cc3d's (the same partition, labels 1.. by first appearance) for 6, 18 and
    26 connectivity."""
    cc3d = pytest.importorskip("cc3d")
    grid = peers.material_grid(dw.Simulation(dw.presets.load("small-wall")))
    rng = np.random.default_rng(0)
    noise = (rng.random((20, 17, 23)) < 0.5).astype(np.uint8) * rng.integers(1, 3, (20, 17, 23), dtype=np.uint8)
    for g in (grid, noise):
        for conn in (6, 18, 26):
            ours, n = _core.connected_components(g, conn)
            theirs, n2 = cc3d.connected_components(g, connectivity=conn, return_N=True)
            assert n == n2
            pairs = np.unique(np.stack([ours.ravel(), theirs.ravel().astype(np.uint32)]), axis=1)
            assert pairs.shape[1] == n + 1  # a bijection between the labellings (0 ↔ 0)


def test_cli_bench_json_with_peers_and_bandwidth():
    """`deepweather bench --json --peers --bandwidth` prints one JSON object with the issue's
    fields, a peer table whose comparisons agree, and per-stage bandwidth floors."""
    r = subprocess.run(
        [sys.executable, "-m", "deepweather", "bench", "small-wall", "--steps", "2", "--json", "--peers", "--bandwidth"],
        capture_output=True, text=True, check=True,
    )
    out = json.loads(r.stdout)
    for k in ("steps_per_s", "median_step_ms", "p99_step_ms", "stage_ms", "particles_per_s", "spring_updates_per_s",
              "generate_s", "peak_rss_mb", "bytes_per_voxel", "voxels", "springs", "peers", "stage_floor_ms", "bandwidth",
              "machine", "divider", "stage_divider_floor_ms"):
        assert k in out, k
    d = out["divider"]
    assert d["lanes"] in (1, 4, 8) and d["sqrt_ns_per_lane"] > 0 and d["div_ns_per_lane"] > 0
    # The springs stage's compute floor is that of its counted work: the small wall's
    # relaxation evaluates springs and updates voxels in the measured steps.
    assert set(out["stage_divider_floor_ms"]) == {"springs"}
    assert out["stage_divider_floor_ms"]["springs"] == pytest.approx(
        stage_divider_floors_ms(out["counters"], out["steps"], d, out["threads"])["springs"]
    ) and out["stage_divider_floor_ms"]["springs"] > 0
    assert out["machine"]["solver_isa"] in ("scalar", "sse2", "avx2", "avx512") and out["machine"]["cpu"]
    assert len(out["stage_ms"]) == 9
    assert {p["stage"] for p in out["peers"]} >= {"marching cubes", "continuum moisture step"}
    assert all(p["agree"] for p in out["peers"]), out["peers"]


def test_divider_floor_counts_a_square_root_and_a_division_per_spring_and_four_per_update():
    """The springs stage's compute floor: per spring evaluated a square root and a division,
    per voxel update a square root and three divisions, at the times per lane given, spread
    over the threads, per step; other counters and stages do not enter it."""
    div = {"sqrt_ns_per_lane": 0.5, "div_ns_per_lane": 0.25, "lanes": 8}
    delta = {"spring_updates": 4_000_000, "voxel_updates": 250_000, "hops": 10**9}
    floors = stage_divider_floors_ms(delta, 2, div, 2)
    # (4e6 · 0.75 + 2.5e5 · 1.25) ns over 2 steps and 2 threads.
    assert floors == {"springs": pytest.approx((4e6 * 0.75 + 2.5e5 * 1.25) / 4 / 1e6)}
    assert stage_divider_floors_ms({}, 1, div, 1) == {"springs": 0.0}


def test_large_wall_preset_generates_coarsened():
    """The large-wall preset (≈ 9.4M voxels at 5.5 mm) is listed and generates; here at
    h = 40 mm (≈ 25k voxels, pipe walls thickened to the voxel) to stay fast."""
    assert "large-wall" in dw.presets.names()
    coarse = [("patch.h", "0.04"), ("inserts.0.wall_thickness", "0.04"), ("inserts.1.wall_thickness", "0.04")]
    sim = dw.Simulation(dw.presets.load("large-wall", coarse))
    assert sim.voxel_count > 10_000 and sim.bricks > 0
