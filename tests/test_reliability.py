"""Reliability: checkpoints resume bit-identically, survive SIGINT and kill -9, and a damaged or
foreign checkpoint is refused with a clear message and exit status 2; a non-finite value stops
a run with exit status 3 and keeps the last good checkpoint."""

import csv
import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

import deepweather as dw

CLI = [sys.executable, "-m", "deepweather"]
# A scene that takes a few seconds, so a signal can land mid-run.
SLOW = ["standard-wall", "--set", "patch.h=0.009", "--set", "simulation.checkpoint_every=25", "--set", "simulation.snapshot_every=1000000", "-q"]


def cli(*args, check=False):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, check=check)


def digest_of(stdout: str) -> str:
    return stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Digest of an uninterrupted 400-step run."""
    out = tmp_path_factory.mktemp("ref") / "run"
    r = cli("run", *SLOW, "--out", out, "--steps", 400, "--digest", check=True)
    return digest_of(r.stdout)


def test_resume_at_step_k_matches_uninterrupted(tmp_path, reference):
    out = tmp_path / "run"
    cli("run", *SLOW, "--out", out, "--steps", 150, check=True)
    r = cli("resume", out, "--steps", 400, "--digest", "-q", check=True)
    assert digest_of(r.stdout) == reference
    rows = (out / "stats.csv").read_text().splitlines()
    assert len(rows) == 1 + 401, "one stats row per step, none duplicated"


def _wait_for_rows(path: Path, n: int, proc, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if path.exists() and path.read_text().count("\n") > n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"run ended early: {proc.returncode} {proc.stderr.read()}")
        time.sleep(0.05)
    raise AssertionError("run made no progress")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "kill-9"])
def test_interrupted_run_resumes_bit_identical(tmp_path, reference, sig):
    out = tmp_path / "run"
    proc = subprocess.Popen([*CLI, "run", *SLOW, "--out", str(out), "--steps", "400"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_rows(out / "stats.csv", 60, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        assert f"deepweather resume {out}" in err
        assert "Traceback" not in err
    else:
        assert proc.returncode == -signal.SIGKILL
    assert (out / "checkpoint.ckpt").exists()
    r = cli("resume", out, "--digest", "-q", check=True)
    assert digest_of(r.stdout) == reference
    assert not list(out.rglob("*.part")) or sig == signal.SIGKILL


@pytest.fixture()
def finished(tmp_path):
    out = tmp_path / "done"
    cli("run", "small-wall", "--out", out, "--steps", 10, "-q", check=True)
    return out


def _resume_error(out):
    r = cli("resume", out, "--steps", 20, "-q")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "panicked" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


def test_truncated_checkpoint_is_refused(finished):
    ck = finished / "checkpoint.ckpt"
    data = ck.read_bytes()
    ck.write_bytes(data[: len(data) // 2])
    assert "truncated checkpoint" in _resume_error(finished)
    ck.write_bytes(data[:10])
    assert "truncated checkpoint" in _resume_error(finished)


def test_corrupted_checkpoint_is_refused(finished):
    ck = finished / "checkpoint.ckpt"
    data = bytearray(ck.read_bytes())
    data[len(data) // 2] ^= 0xFF
    ck.write_bytes(bytes(data))
    assert "corrupted checkpoint (checksum" in _resume_error(finished)
    ck.write_bytes(b"garbage" * 100)
    assert "not a deepweather checkpoint" in _resume_error(finished)


def test_checkpoint_of_another_version_is_refused(finished):
    ck = finished / "checkpoint.ckpt"
    data = bytearray(ck.read_bytes())
    (current,) = struct.unpack("<I", bytes(data[8:12]))
    data[8:12] = struct.pack("<I", 99)
    ck.write_bytes(bytes(data))
    assert f"checkpoint format version 99, this deepweather reads version {current}" in _resume_error(finished)


def test_checkpoint_of_another_scene_is_refused(finished, tmp_path):
    other = tmp_path / "other"
    cli("run", "small-wall", "--out", other, "--steps", 10, "--set", "simulation.dt=0.5", "-q", check=True)
    (finished / "checkpoint.ckpt").write_bytes((other / "checkpoint.ckpt").read_bytes())
    assert "checkpoint belongs to another scene" in _resume_error(finished)


def test_non_empty_output_folder_needs_overwrite(finished):
    r = cli("run", "small-wall", "--out", finished, "--steps", 5, "-q")
    assert r.returncode == 2
    assert r.stderr.strip() == f"error: {finished}: folder is not empty; pass --overwrite to replace it, or `deepweather resume {finished}` to continue its run"
    cli("run", "small-wall", "--out", finished, "--steps", 5, "-q", "--overwrite", check=True)
    assert json.loads((finished / "summary.json").read_text())["steps"] == 5


def test_memory_refusal_names_estimate_and_voxel_size():
    with pytest.raises(dw.SceneError) as e:
        dw.Simulation(dw.presets.load("standard-wall", [("patch.h", "0.0004")]))
    msg = e.value.args[0]
    assert "GiB of memory is available; use patch.h ≥" in msg


# small-wall with water-filled cavities freezing from the first step: ice pushes, the springs
# stage moves voxels in every step.
ICE = ["small-wall", "--set", "materials.space.theta_i=1.0", "--set", "climate.phases.0.temperature_c=-5",
       "--set", "simulation.checkpoint_every=8", "-q", "--no-smooth", "--no-fields"]
FAULT = {"DEEPWEATHER_TEST_NONFINITE": "springs:19"}  # test hook: a NaN where springs write, step 20


def test_nonfinite_value_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    """A non-finite value from the springs stage stops the run with exit status 3 and one line
    naming stage, step, voxel, cell, material and parameters; the checkpoint on disk stays the
    good state of step 16; `resume` repeats the failure at the same step and leaves the
    checkpoint alone, and (without the fault) ends identical to a run that never failed."""
    out = tmp_path / "run"
    env = {**os.environ, **FAULT}
    r = subprocess.run([*CLI, "run", *ICE, "--out", str(out), "--steps", "24"], capture_output=True, text=True, env=env)
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr and "panicked" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    line = lines[0]
    assert re.search(r"non-finite position \(NaN\) produced by stage 4 \(springs\) in step 20 at voxel \d+ \(cell \d+, \d+, \d+; [a-z_]+\)", line), line
    assert re.search(r"most likely responsible: materials\.[a-z_]+\.young_modulus_pa, .*mechanics\.iterations", line), line
    assert f"the last good checkpoint (step 16) is kept in {out / 'checkpoint.ckpt'}" in line, line
    assert "change one of these parameters" in line
    assert not (out / "summary.json").exists()
    rows = list(csv.DictReader(open(out / "stats.csv", newline="")))
    assert rows[-1]["step"] == "20" and float(rows[-1]["nonfinite_values"]) >= 1
    assert all(float(r["nonfinite_values"]) == 0 for r in rows[:-1])

    # The checkpoint is the state of step 16 of a run that never failed.
    scene = dw.Scene.from_toml(out / "scene.toml")
    clean = dw.Simulation(scene)
    clean.step(16)
    kept = dw.Simulation.from_checkpoint(scene, out / "checkpoint.ckpt")
    assert kept.step_index == 16 and kept.digest() == clean.digest()

    # Resuming repeats the failure (same value at the same step) and keeps the checkpoint.
    before = (out / "checkpoint.ckpt").read_bytes()
    again = subprocess.run([*CLI, "resume", str(out), "-q"], capture_output=True, text=True, env=env)
    assert again.returncode == 3 and again.stderr.strip() == line
    assert (out / "checkpoint.ckpt").read_bytes() == before

    # Without the fault, resume ends where an uninterrupted clean run ends.
    done = cli("resume", out, "-q", "--digest", check=True)
    clean.step(8)
    assert digest_of(done.stdout) == clean.digest()


def test_fault_hook_rejects_stages_without_floats(tmp_path):
    env = {**os.environ, "DEEPWEATHER_TEST_NONFINITE": "connectivity:3"}
    r = subprocess.run([*CLI, "run", "small-wall", "--out", str(tmp_path / "x"), "--steps", "5", "-q"], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "cannot inject a non-finite value after stage `connectivity`" in r.stderr
    assert not (tmp_path / "x").exists()


def test_python_api_raises_numerical_error_once_and_refuses_the_checkpoint(tmp_path):
    scene = dw.presets.load("small-wall")
    sim = dw.Simulation(scene)
    sim._core._inject_nonfinite("water", 2)
    with pytest.raises(dw.NumericalError) as e:
        sim.step(10)
    assert isinstance(e.value, dw.DeepweatherError)
    message, stage, step, voxel = e.value.args
    assert (stage, step, sim.step_index) == ("water", 3, 3)
    info = sim.numerical_error
    assert info["message"] == message and info["voxel"] == voxel and info["quantity"] == "saturation"
    assert "simulation.dt" in info["parameters"] and info["material"] in dw.MATERIALS
    assert sim.stats()["nonfinite_values"] == 1
    sim.step(2)  # quarantined: stepping goes on, the error is not raised again
    assert sim.step_index == 5
    with pytest.raises(dw.CheckpointError, match="checkpoint not written, the state is unsound: non-finite saturation"):
        sim.save_checkpoint(tmp_path / "c.ckpt")
    assert not (tmp_path / "c.ckpt").exists()
    assert dw.Simulation(scene).numerical_error is None
