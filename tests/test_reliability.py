"""Reliability: checkpoints resume bit-identically, survive SIGINT and kill -9, and a damaged or
foreign checkpoint is refused with a clear message and exit status 2."""

import json
import os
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
