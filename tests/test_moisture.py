"""deepweather.moisture: calibration report and the validation files (DESIGN §5)."""

import csv
import json

import numpy as np
import pytest

from deepweather import moisture


def test_calibrate_report_derives_d0_from_sorptivity():
    r = moisture.calibrate_report("lime_plaster")
    p = r["params"]
    # S = c(B)·Δθ·√D_s with c(7) ≈ 0.515 and D₀ = D_s·e^{−B}.
    s = p["s_m_s05"]
    assert s == pytest.approx(1.0e-3 / np.sqrt(60.0))
    assert p["sorptivity_constant"] == pytest.approx(0.515, rel=0.005)
    assert p["d_s_m2_s"] == pytest.approx((s / (p["sorptivity_constant"] * p["delta_theta"])) ** 2)
    assert p["d0_m2_s"] == pytest.approx(p["d_s_m2_s"] * np.exp(-p["b"]))
    assert r["achieved"]["S_fit_continuum_mm_min05"] == pytest.approx(1.0, rel=0.02)
    assert "particles" in moisture.format_calibration(r)


def test_calibrate_unknown_material_is_an_error():
    with pytest.raises(ValueError, match="unknown material"):
        moisture.calibrate_report("cheese")


def test_validate_moisture_writes_documented_files(tmp_path):
    s = moisture.validate_moisture("brick", tmp_path, lateral=4, steps=64)
    with open(tmp_path / "profiles.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", "depth_m", "theta_particles", "theta_continuum"]
    assert len(rows) > 10
    with open(tmp_path / "uptake.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", "uptake_particles_m", "uptake_continuum_m"]
    assert len(rows) == 65
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ["S_mm_min05", "theta_s", "theta_i", "B", "D0_m2_s", "S_fit_particles_mm_min05",
                "S_fit_continuum_mm_min05", "r2_particles", "r2_continuum", "nrmse_profiles"]:
        assert key in summary
    assert summary["r2_continuum"] > 0.99
    png = (tmp_path / "profiles.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert s["files"][-1].endswith("profiles.png")


def test_cli_calibrate_and_validate(tmp_path):
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "deepweather", "calibrate", "brick", "--json"], capture_output=True, text=True, check=True)
    rep = json.loads(r.stdout)
    assert rep["material"] == "brick"
    assert abs(rep["achieved"]["S_fit_continuum_mm_min05"] - rep["params"]["s_mm_min05"]) < 0.02 * rep["params"]["s_mm_min05"]
    r = subprocess.run([sys.executable, "-m", "deepweather", "calibrate", "glass"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: glass: unknown material")
    out = tmp_path / "vm"
    subprocess.run([sys.executable, "-m", "deepweather", "validate", "moisture", "--material", "concrete", "--out", str(out)], capture_output=True, text=True, check=True)
    for name in ("profiles.csv", "uptake.csv", "summary.json", "profiles.png"):
        assert (out / name).exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["nrmse_profiles"] <= 0.10
