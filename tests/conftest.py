"""Shared fixtures: one small run with every snapshot output, made once per test session."""

import subprocess
import sys

import pytest


@pytest.fixture(scope="session")
def outputs_run(tmp_path_factory):
    """``small-wall``, 20 steps, snapshots at 0, 10, 20, with smooth meshes and fields."""
    out = tmp_path_factory.mktemp("outputs") / "small"
    subprocess.run(
        [sys.executable, "-m", "deepweather", "run", "small-wall", "--out", str(out), "--steps", "20",
         "--set", "simulation.snapshot_every=10", "-q"],
        capture_output=True, text=True, check=True,
    )
    return out
