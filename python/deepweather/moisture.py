"""Moisture: material calibration and the validation of the water stage (DESIGN §5).

No physics here: the core derives the parameters (``calibrate.rs``) and runs the ponded-face
uptake experiment in both transport modes (``validate.rs``); this module writes the files.

- :func:`calibrate_report` — what ``deepweather calibrate MATERIAL [--json]`` prints: D₀ and
  the particle parameters derived from sorptivity S, θ_s, θ_i and B, and the sorptivity each
  transport mode then achieves.
- :func:`validate_moisture` — what ``deepweather validate moisture --out DIR`` writes:
  ``profiles.csv``, ``uptake.csv``, ``summary.json`` and ``profiles.png`` (paper Fig. 7 style).
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from deepweather import _core

__all__ = ["calibrate_report", "validate_moisture", "write_validation", "plot_profiles"]


def _core_scene(scene: Any) -> Any:
    if scene is None:
        return None
    return getattr(scene, "_core", scene)


def calibrate_report(material: str, scene: Any = None) -> dict:
    """Derived water parameters of ``material`` (from ``scene``'s materials and lattice spacing,
    or the defaults) and the sorptivity each transport mode achieves.

    Keys: ``material``, ``params`` (S in mm/min^½ and m/s^½, θ_s, θ_i, Δθ, B, the exact
    sorptivity constant c(B) = S/(Δθ·√D_s) and Parlange's, D_s and D₀ in m²/s, the walk
    conductance, the fitted absorption curve and walk constant, the ponded intake q_p),
    ``config`` (the quick experiment) and ``achieved`` (its summary: fitted S per mode, R²,
    NRMSE between the modes' profiles).
    """
    return _core.calibrate(material, _core_scene(scene))


def format_calibration(report: dict) -> str:
    """A short human-readable table of a :func:`calibrate_report` result."""
    p = report["params"]
    a = report["achieved"]
    curve = p["walk"]["curve"]
    curve_s = ", ".join(f"{k}={v}" for k, v in curve.items() if k != "kind")
    lines = [
        f"material            {report['material']}",
        f"sorptivity S        {p['s_mm_min05']:.4g} mm/min^½ ({p['s_m_s05']:.4g} m/s^½)",
        f"theta_s, theta_i    {p['theta_s']:.4g}, {p['theta_i']:.4g}",
        f"B                   {p['b']:.4g}",
        f"c(B)=S/(Δθ√D_s)     {p['sorptivity_constant']:.4f} (Parlange {p['parlange_constant']:.4f})",
        f"D_s, D0             {p['d_s_m2_s']:.4g}, {p['d0_m2_s']:.4g} m²/s",
        f"absorption curve    {curve['kind']} ({curve_s})",
        f"walk constant c_w   {p['walk']['c_walk']:.4f}",
        f"ponded intake q_p   {p['intake_mm_h']:.4g} mm/h at h = {p['h_m']:.4g} m",
        f"achieved S          particles {a['S_fit_particles_mm_min05']:.4g}, "
        f"continuum {a['S_fit_continuum_mm_min05']:.4g} mm/min^½",
        f"R² uptake vs √t     particles {a['r2_particles']:.5f}, continuum {a['r2_continuum']:.5f}",
        f"profile NRMSE       {a['nrmse_profiles']:.4f}",
    ]
    return "\n".join(lines)


def validate_moisture(material: str = "lime_plaster", out_dir: str | os.PathLike = "validate-moisture",
                      scene: Any = None, **config: Any) -> dict:
    """Runs the ponded-face uptake experiment for ``material`` in both transport modes and
    writes ``profiles.csv``, ``uptake.csv``, ``summary.json`` and ``profiles.png`` into
    ``out_dir``. ``config`` may set ``h`` (m), ``lateral``, ``steps``, ``seed``.

    Returns the summary dict, with ``files`` listing what was written.
    """
    result = _core.validate_moisture(material, _core_scene(scene), **config)
    files = write_validation(result, out_dir)
    summary = dict(result["summary"])
    summary["files"] = files
    return summary


def write_validation(result: dict, out_dir: str | os.PathLike) -> list[str]:
    """Writes the files of a validation result (as returned by the core)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    prof = result["profiles"]
    up = result["uptake"]
    cols = ["time_s", "depth_m", "theta_particles", "theta_continuum"]
    with open(out / "profiles.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in zip(*(np.asarray(prof[c]) for c in cols)):
            w.writerow([repr(float(x)) for x in row])
    ucols = ["time_s", "uptake_particles_m", "uptake_continuum_m"]
    with open(out / "uptake.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(ucols)
        for row in zip(*(np.asarray(up[c]) for c in ucols)):
            w.writerow([repr(float(x)) for x in row])
    with open(out / "summary.json", "w") as f:
        json.dump(result["summary"], f, indent=2)
        f.write("\n")
    plot_profiles(result, out / "profiles.png")
    return [str(out / n) for n in ("profiles.csv", "uptake.csv", "summary.json", "profiles.png")]


def plot_profiles(result: dict, path: str | os.PathLike) -> None:
    """Paper Fig. 7 style: volume fractional saturation θ against depth at several times,
    particles (markers) and continuum (lines) on the same axes; an inset-free second panel
    shows uptake against √t."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prof = result["profiles"]
    up = result["uptake"]
    s = result["summary"]
    t = np.asarray(prof["time_s"])
    depth_mm = np.asarray(prof["depth_m"]) * 1000.0
    tp = np.asarray(prof["theta_particles"])
    tc = np.asarray(prof["theta_continuum"])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    colours = plt.cm.viridis(np.linspace(0.1, 0.85, len(np.unique(t))))
    for c, ti in zip(colours, np.unique(t)):
        sel = t == ti
        label = f"t = {ti / 60:.0f} min" if ti >= 60 else f"t = {ti:.0f} s"
        ax.plot(depth_mm[sel], tc[sel], "-", color=c, lw=2, label=f"{label} continuum (Eq. 4)")
        ax.plot(depth_mm[sel], tp[sel], "o", color=c, ms=3.5, label=f"{label} particles")
    ax.axhline(s["theta_s"], color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("depth below the wetted face z (mm)")
    ax.set_ylabel("volume fractional saturation θ (m³/m³)")
    ax.set_ylim(0, s["theta_s"] * 1.12)
    ax.set_xlim(0, depth_mm.max())
    ax.set_title(
        f"{s['material']}: S = {s['S_mm_min05']:g} mm/min^½, θ_s = {s['theta_s']:g}, B = {s['B']:g}"
        f" — NRMSE {s['nrmse_profiles']:.3f}",
        fontsize=10,
    )
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    ax.grid(alpha=0.3)
    st = np.sqrt(np.asarray(up["time_s"]) / 60.0)
    ax2.plot(st, np.asarray(up["uptake_continuum_m"]) * 1000.0, "-", color="C0", lw=2,
             label=f"continuum, S = {s['S_fit_continuum_mm_min05']:.3f}")
    ax2.plot(st, np.asarray(up["uptake_particles_m"]) * 1000.0, "--", color="C3", lw=1.5,
             label=f"particles, S = {s['S_fit_particles_mm_min05']:.3f}")
    ax2.plot(st, s["S_mm_min05"] * st, ":", color="k", lw=1, label=f"i = S·√t, S = {s['S_mm_min05']:g}")
    ax2.set_xlabel("√t (min^½)")
    ax2.set_ylabel("cumulative uptake i (mm)")
    ax2.set_title("uptake against √t (sorptivity law)", fontsize=10)
    ax2.legend(fontsize=8, loc="upper left")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
