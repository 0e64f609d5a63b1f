"""Determinism (DESIGN §11, issue #9): for every preset, at a small size, separate
``deepweather run --digest`` processes — one on 1 thread, two on 2 threads — print the same
state digest as their last line, and it is not the digest of the wall as generated.

Each preset (whatever ``dw.presets.names()`` lists) is coarsened to about ``TARGET_VOXELS``
voxels and made to weather at once: frost from the first step with water-filled cavities (ice
pushes, springs break, cracks form) and wet iron (it turns to rust, which debonds from its
host). Presets without iron or cavities (plaster over brick) exercise rain, water transport and
frost. The same check in-process, step by step: ``crates/deepweather-core/tests/determinism.rs``.
"""

import json
import math
import subprocess
import sys
import tomllib

import pytest

import deepweather as dw

CLI = [sys.executable, "-m", "deepweather"]
TARGET_VOXELS = 15_000
STEPS = 8
WEATHER = [("materials.space.theta_i", "1.0"), ("materials.iron.theta_i", "0.02"), ("climate.phases.0.temperature_c", "-5")]


def small(name: str) -> list[tuple[str, str]]:
    """Overrides that coarsen preset ``name`` to about TARGET_VOXELS voxels (as far as its
    layers, bricks and pipes allow) and make it weather at once."""
    patch = tomllib.loads(dw.presets.load(name).to_toml())["patch"]
    h0 = patch["h"]
    h = max(h0, (math.prod(patch["size"]) / TARGET_VOXELS) ** (1 / 3))
    while True:
        overrides = [("patch.h", f"{h:.4g}"), *WEATHER]
        try:
            dw.presets.load(name, overrides)
            return overrides
        except dw.SceneError:
            if h <= h0:
                raise
            h = max(h0, h * 0.85)


def run_digest(name: str, overrides, threads: int, out) -> str:
    sets = [a for k, v in overrides for a in ("--set", f"{k}={v}")]
    r = subprocess.run(
        [*CLI, "run", name, *sets, "--steps", str(STEPS), "--threads", str(threads), "--out", str(out), "--digest", "-q", "--no-smooth", "--no-fields"],
        capture_output=True, text=True,
    )
    assert r.returncode == 0, r.stderr
    return r.stdout.strip().splitlines()[-1]


@pytest.mark.parametrize("name", dw.presets.names())
def test_preset_digest_identical_across_processes_and_threads(name, tmp_path):
    overrides = small(name)
    digests = [run_digest(name, overrides, t, tmp_path / f"run{i}") for i, t in enumerate((1, 2, 2))]
    assert digests[0] == digests[1] == digests[2], digests
    generated = dw.Simulation(dw.presets.load(name, overrides)).digest()
    assert digests[0] != generated, "the state evolved"
    final = json.loads((tmp_path / "run0" / "summary.json").read_text())["final"]
    assert final["rain_in_l"] > 0
    if final["voxels_rust"] + final["voxels_ice"] > 0:
        assert final["springs_broken"] > 0
    assert final["nonfinite_values"] == 0
