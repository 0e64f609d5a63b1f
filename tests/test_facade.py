"""Facade runs on a Dask cluster: a real ``dask scheduler`` and two ``dask worker`` processes on
127.0.0.1; one worker is killed mid-tile and the facade still completes, every tile bit-identical
to a single-process run; ``--resume`` skips finished tiles; bad sizes are one-line errors."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

import deepweather as dw  # noqa: E402
from deepweather import facade  # noqa: E402
from deepweather.run import run as run_scene  # noqa: E402

CLI = [sys.executable, "-m", "deepweather"]
DASK = [sys.executable, "-m", "dask"]
# 4 tiles of small-wall at h = 1 cm, frames at the start and the end only.
SCENE = ["small-wall", "--set", "patch.h=0.01", "--set", "simulation.snapshot_every=1000000"]
OVERRIDES = [("patch.h", "0.01"), ("simulation.snapshot_every", "1000000")]
TILE_S = 2.0  # wanted seconds per tile, so that a kill lands mid-tile


@pytest.fixture(scope="module")
def steps(tmp_path_factory):
    """Steps for a tile of about TILE_S seconds on this machine (whatever the stages cost)."""
    scene = dw.Scene.load("small-wall", OVERRIDES)
    t0 = time.perf_counter()
    run_scene(scene, tmp_path_factory.mktemp("calibrate") / "run", steps=500, progress=False, threads=1)
    per_step = (time.perf_counter() - t0) / 500
    return int(min(40_000, max(300, TILE_S / per_step)) // 100 * 100)


def cli(*args, timeout=120):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def _wait(predicate, timeout, what):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _stop(proc):
    if proc.poll() is None:
        proc.kill()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


@pytest.fixture
def cluster(tmp_path):
    """A scheduler and two single-threaded workers (no nanny, so a killed worker stays dead)."""
    sched_file = tmp_path / "scheduler.json"
    log = open(tmp_path / "dask.log", "w")
    procs = []
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    try:
        procs.append(subprocess.Popen(
            [*DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
            stdout=log, stderr=subprocess.STDOUT, env=env))
        _wait(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 60, "the scheduler")
        time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        workers = []
        for _ in range(2):
            w = subprocess.Popen(
                [*DASK, "worker", address, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1", "--no-nanny",
                 "--no-dashboard", "--death-timeout", "60"],
                stdout=log, stderr=subprocess.STDOUT, env=env)
            procs.append(w)
            workers.append(w)
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        for p in reversed(procs):
            _stop(p)
        log.close()


def _tile_digests_single_process(tmp: Path, steps: int) -> dict:
    """Every tile of the facade run again in this process, from its plan."""
    scene = dw.Scene.load("small-wall", OVERRIDES)
    p = facade.plan(scene, (0.32, 0.32), (0.16, 0.16), steps=steps, seed=5)
    digests = {}
    for t in p.tiles:
        tile_scene = dw.Scene(dw._core.Scene.from_toml_bytes(t.scene_toml.encode(), []), t.name)
        digests[t.name] = run_scene(tile_scene, tmp / t.name, progress=False, threads=1)["digest"]
    return digests


def test_facade_survives_a_killed_worker(cluster, tmp_path, steps):
    address, workers = cluster
    out = tmp_path / "facade"
    args = ["--size", "0.32,0.32", "--tile", "0.16,0.16", "--steps", str(steps), "--seed", "5"]
    proc = subprocess.Popen([*CLI, "facade", *SCENE, *args, "--out", str(out), "--scheduler", address, "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        victim = workers[0]
        # Kill worker 0 while it is inside a tile: its tile's .part folder has stats rows.
        mid = []

        def victim_mid_tile():
            for part in (out / "tiles").glob(f".T*.{victim.pid}.*.part"):
                stats = part / "stats.csv"
                if stats.exists() and stats.read_text().count("\n") > 2:
                    mid.append(part.name.split(".")[1])
                    return True
            assert proc.poll() is None, f"facade ended before the kill: {proc.communicate()}"
            return False

        _wait(victim_mid_tile, 60, "worker 0 to be mid-tile")
        victim.send_signal(signal.SIGKILL)
        killed_tile = mid[0]
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        _stop(proc)
    assert proc.returncode == 0, stderr
    assert f"cluster: {address}; dashboard:" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tiles_run"] == 4 and summary["grid"] == [2, 2] and summary["steps"] == steps
    by_name = {t["name"]: t for t in summary["tiles"]}
    assert set(by_name) == {"T000_000", "T001_000", "T000_001", "T001_001"}
    survivor = workers[1].pid
    assert by_name[killed_tile]["worker"].endswith(f":{survivor}"), "the killed worker's tile was retried on the other worker"
    assert not list((out / "tiles").glob(".*.part")), "temporary tile folders are cleaned up"
    for name, t in by_name.items():
        s = json.loads((out / "tiles" / name / "summary.json").read_text())
        assert s["steps"] == steps and s["seed"] == t["seed"] == facade.tile_seed(5, t["ix"], t["iy"])
        assert s["digest"] == t["digest"]
    # Bit for bit against single-process runs of the same tiles.
    single = _tile_digests_single_process(tmp_path / "single", steps)
    assert single == {n: t["digest"] for n, t in by_name.items()}
    # Stitched facade frames: one per snapshot, spanning the whole facade.
    frames = sorted((out / "facade").glob("*.glb"))
    assert [f.name for f in frames] == ["000000.glb", f"{steps:06d}.glb"]
    import trimesh

    stitched = trimesh.load(frames[-1], force="scene")
    lo, hi = stitched.bounds
    assert abs(lo[0]) < 1e-6 and abs(lo[1]) < 1e-6 and abs(hi[0] - 0.32) < 1e-6 and abs(hi[1] - 0.32) < 1e-6
    # The seams are inside the facade: no faces on them, the tiles' other faces all kept.
    tile_faces = sum(len(g.faces) for n in by_name for g in trimesh.load(out / "tiles" / n / "frames" / frames[-1].name, force="scene").geometry.values())
    faces = [g for g in stitched.geometry.values()]
    assert 0 < sum(len(g.faces) for g in faces) < tile_faces
    for g in faces:
        c, nrm = g.triangles_center, g.face_normals
        for axis in (0, 1):
            assert not ((abs(c[:, axis] - 0.16) < 1e-6) & (abs(nrm[:, axis]) > 0.5)).any()
    # Exposure: the top row gets more rain than the bottom row, edges as set in the plan.
    plan = json.loads((out / "facade.json").read_text())
    e = {t["name"]: t["exposure"] for t in plan["tiles"]}
    assert e["T000_001"] > e["T000_000"]
    import tomllib

    for name in e:
        phases = tomllib.loads((out / "tiles" / name / "scene.toml").read_text())["climate"]["phases"]
        assert abs(phases[0]["rain_mm_h"] - 20.0 * e[name]) < 1e-9 and phases[1]["rain_mm_h"] == 0.0


def test_resume_skips_finished_tiles(tmp_path):
    out = tmp_path / "facade"
    args = ["facade", *SCENE, "--size", "0.32,0.16", "--tile", "0.16,0.16", "--steps", "20", "--out", out, "--workers", "1", "-q"]
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    first = json.loads((out / "summary.json").read_text())
    kept = out / "tiles" / "T000_000" / "summary.json"
    mtime = kept.stat().st_mtime_ns
    shutil.rmtree(out / "tiles" / "T001_000")
    r = cli(*args, "--resume")
    assert r.returncode == 0, r.stderr
    assert "1 of 2 tiles already finished" in r.stderr
    second = json.loads((out / "summary.json").read_text())
    assert second["tiles_run"] == 1 and second["tiles_skipped"] == 1
    assert kept.stat().st_mtime_ns == mtime, "the finished tile was not run again"
    assert [t["digest"] for t in second["tiles"]] == [t["digest"] for t in first["tiles"]]
    # Without --resume a non-empty folder is refused; with other options --resume is refused.
    r = cli(*args)
    assert r.returncode == 2 and "--resume" in r.stderr
    r = cli(*[a if a != "20" else "30" for a in args], "--resume")
    assert r.returncode == 2 and "different facade" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "size,tile,needle",
    [
        ("1,1", "0.3,0.3", "not a whole number of tiles"),
        ("0.32", "0.16,0.16", "expected W,H"),
        ("abc,1", "0.16,0.16", "expected W,H"),
        ("0.32,0.32", "0.5,0.16", "exceeds the facade width"),
        ("0.32,-1", "0.16,0.16", "> 0"),
        ("0.32,0.32", "0.16,nan", "finite"),
        ("0.3,0.3", "0.015,0.015", "whole number of voxels"),
    ],
)
def test_bad_size_or_tile_is_one_line_exit_2(tmp_path, size, tile, needle):
    r = cli("facade", *SCENE, "--size", size, "--tile", tile, "--out", tmp_path / "f", "-q")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert not (tmp_path / "f").exists()


def test_tile_seeds_are_stable_and_distinct():
    seeds = {facade.tile_seed(1, ix, iy) for ix in range(10) for iy in range(10)}
    assert len(seeds) == 100 and all(0 <= s < 2**63 for s in seeds)
    assert facade.tile_seed(1, 0, 0) == facade.tile_seed(1, 0, 0) != facade.tile_seed(2, 0, 0)


def test_exposure_is_highest_at_the_top_corners():
    e = facade.EXPOSURES["driving-rain"]
    assert abs(e(0.0, 1.0) - 1.0) < 0.01
    assert e(0.5, 0.95) > e(0.5, 0.5) > e(0.5, 0.05)
    assert e(0.02, 0.5) > e(0.5, 0.5)
    assert facade.EXPOSURES["uniform"](0.3, 0.7) == 1.0
