"""Plots of a run folder (the ``plot`` command): the stats over time and cross-sections of a
snapshot's fields coloured by material, saturation and displacement (like paper Fig. 6).

Reads ``DIR/stats.csv``, ``DIR/scene.toml`` and ``DIR/fields/NNNNNN.vti``; writes PNGs into
``DIR/plots/`` (or ``out``). Columns the run did not write are skipped and reported.
"""

from __future__ import annotations

import csv
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# (title, y label, [(column, label, scale)]): a panel per entry, drawn if any column exists.
STATS_PANELS = [
    ("Water held in the wall", "water, L", [("water_held_l", "water held", 1.0)]),
    ("Rust and ice", "volume, L", [("rust_volume_l", "rust", 1.0), ("ice_volume_l", "ice", 1.0)]),
    ("Rust and ice voxels", "volume (voxels × h³), L", [("voxels_rust", "rust", None), ("voxels_ice", "ice", None)]),
    ("Broken springs", "springs", [("springs_broken", "broken springs", 1.0)]),
    ("Cracks", "cracks", [("cracks", "cracks", 1.0)]),
    ("Fallen volume", "volume, L", [("fallen_volume_l", "fallen", 1.0), ("fallen_voxels", "fallen", None)]),
]
"""``scale`` None: voxels, converted to litres with the run's h³."""


@dataclass
class PlotResult:
    written: list[Path] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


def read_stats(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise ValueError(f"{path}: no rows")
    header, body = rows[0], rows[1:]
    data = np.array([[float(x) for x in r] for r in body], dtype=float).reshape(len(body), len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


def run_h(run_dir: Path) -> float:
    """Voxel size h of a run, m (from its scene.toml)."""
    with open(run_dir / "scene.toml", "rb") as f:
        return float(tomllib.load(f)["patch"]["h"])


def plot_stats(run_dir: Path, png: Path) -> tuple[Path, list[str]]:
    """The stats over time; returns the PNG and the columns that were missing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = read_stats(run_dir / "stats.csv")
    h = run_h(run_dir)
    unit, per = time_unit(float(stats["time_s"][-1]))
    t = stats["time_s"] / per
    skipped = []
    panels = []
    have_volumes = any(c in stats for c in ("rust_volume_l", "ice_volume_l"))
    for title, ylabel, cols in STATS_PANELS:
        if title == "Rust and ice voxels" and have_volumes:
            continue  # the stage's own volumes (pores filled) beat voxel counts
        present = [c for c in cols if c[0] in stats]
        # One column for fallen volume: litres if written, else voxels × h³.
        if title == "Fallen volume" and present:
            present = present[:1]
        missing = [c[0] for c in cols if c[0] not in stats and not (title == "Fallen volume" and present)]
        note = "; plotted voxels × h³ instead" if title == "Rust and ice" and not have_volumes and "voxels_rust" in stats else ""
        skipped += [f"column {c} (not in stats.csv{note})" for c in missing]
        if present:
            panels.append((title, ylabel, present))
    if not panels:
        raise ValueError(f"{run_dir / 'stats.csv'}: none of the plotted columns is present")
    n = len(panels)
    ncol = 2 if n > 1 else 1
    nrow = (n + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.0 * nrow), squeeze=False, constrained_layout=True)
    for ax, (title, ylabel, cols) in zip(axes.ravel(), panels):
        top = 0.0
        for col, label, scale in cols:
            y = stats[col] * (h**3 * 1000.0 if scale is None else scale)
            ax.plot(t, y, label=label, lw=1.6)
            top = max(top, float(np.nanmax(y))) if len(y) else top
        ax.set_ylim(0.0, top * 1.08 if top > 0 else 1.0)  # every plotted quantity is ≥ 0
        ax.set_title(title)
        ax.set_xlabel(f"time, {unit}")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    fig.suptitle(f"{run_dir.name}: {len(t) - 1} steps, {t[-1]:.3g} {unit} simulated")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png, skipped


def time_unit(t_s: float) -> tuple[str, float]:
    """A readable unit for times up to ``t_s``: (name, seconds per unit)."""
    if t_s < 120:
        return "s", 1.0
    if t_s < 2 * 3600:
        return "min", 60.0
    if t_s < 3 * 86400:
        return "h", 3600.0
    return "days", 86400.0


def parse_plane(spec: str) -> tuple[int, float]:
    """``"x=0.45"`` → (0, 0.45): axis and coordinate, m (patch axes; z = depth into the wall)."""
    try:
        axis, value = spec.split("=")
        k = "xyz".index(axis.strip().lower())
        return k, float(value)
    except ValueError:
        raise ValueError(f"--section {spec}: expected x=M, y=M or z=M (metres, patch axes), e.g. x=0.45") from None


def section_slices(fields, k: int, value: float):
    """The 2-D slices of every array at plane axis ``k`` = ``value``, with the axes shown:
    (slices, (horizontal axis, vertical axis), extent)."""
    coords = fields.axis(k)
    i = int(np.clip(np.round((value - fields.origin[k]) / fields.h - 0.5), 0, len(coords) - 1))
    # Horizontal and vertical axes of the picture: x-plane → (z, y); y-plane → (x, z); z-plane → (x, y).
    hv = {0: (2, 1), 1: (0, 2), 2: (0, 1)}[k]
    out = {}
    for name, a in fields.arrays.items():
        s = np.take(a, i, axis=k)
        # s is indexed by the two remaining axes in increasing order; put vertical first.
        rest = [ax for ax in range(3) if ax != k]
        s = np.moveaxis(s, [rest.index(hv[1]), rest.index(hv[0])], [0, 1])
        out[name] = s
    ext = []
    for ax in hv:
        c = fields.axis(ax)
        ext += [c[0] - fields.h / 2, c[-1] + fields.h / 2]
    return out, hv, ext, coords[i]


EMPTY_COLOUR = (0.86, 0.87, 0.89)
SECTION_COLOURS = {"space": [0.55, 0.62, 0.75]}
"""Section colours that differ from the glTF looks (space, black there, reads as a hole)."""


def plot_section(fields, spec: str, png: Path, looks: dict) -> Path:
    """Three panels at one plane: material, saturation, displacement magnitude."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    k, value = parse_plane(spec)
    slices, hv, ext, at = section_slices(fields, k, value)
    mat = slices["material"].astype(int)
    empty = mat < 0
    names = fields.material_names
    present = [c for c in np.unique(mat) if c >= 0]
    colours = np.array([SECTION_COLOURS.get(n) or _srgb(looks.get(n, ([0.7, 0.7, 0.7],))[0]) for n in names] + [list(EMPTY_COLOUR)])
    idx = np.where(empty, len(names), mat)
    axis_name = {0: "x (across), m", 1: "y (up), m", 2: "z (depth), m"}
    aspect = (ext[1] - ext[0]) / max(ext[3] - ext[2], 1e-9)
    if aspect <= 2.0:  # side by side
        panel_h = 4.6
        panel_w = min(max(panel_h * aspect, 1.5), 6.0)
        fig, axes = plt.subplots(1, 3, figsize=(3 * (panel_w + 1.3) + 0.3, panel_h + 1.6), constrained_layout=True)
    else:  # a wide, flat section: one above the other
        panel_w = 8.0
        panel_h = max(panel_w / aspect, 1.0)
        fig, axes = plt.subplots(3, 1, figsize=(panel_w + 2.0, 3 * (panel_h + 0.9) + 1.2), constrained_layout=True)
    extent = ext if hv[1] != 2 else [ext[0], ext[1], ext[3], ext[2]]  # depth grows downwards
    origin = "lower" if hv[1] != 2 else "upper"
    ax = axes[0]
    ax.imshow(colours[idx], origin=origin, extent=extent, interpolation="nearest")
    handles = [Patch(facecolor=colours[c], edgecolor="0.3", label=names[c].replace("_", " ")) for c in present]
    handles.append(Patch(facecolor=EMPTY_COLOUR, edgecolor="0.3", label="air / empty"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 6), fontsize=8, frameon=False)
    ax.set_title("material")
    sat = np.ma.masked_where(empty, slices["saturation"])
    im = axes[1].imshow(sat, origin=origin, extent=extent, cmap="Blues", vmin=0.0, vmax=1.0, interpolation="nearest")
    fig.colorbar(im, ax=axes[1], label="saturation", shrink=0.8)
    axes[1].set_title("saturation")
    disp = np.ma.masked_where(empty, slices["displacement_magnitude"] * 1000.0)
    vmax = max(float(disp.max()) if disp.count() else 0.0, 1e-3)
    im = axes[2].imshow(disp, origin=origin, extent=extent, cmap="magma_r", vmin=0.0, vmax=vmax, interpolation="nearest")
    fig.colorbar(im, ax=axes[2], label="displacement, mm", shrink=0.8)
    axes[2].set_title("displacement")
    for ax in axes:
        ax.set_xlabel(axis_name[hv[0]])
        ax.set_ylabel(axis_name[hv[1]])
        ax.set_facecolor(EMPTY_COLOUR)
    unit, per = time_unit(fields.time_s)
    fig.suptitle(f"section {'xyz'[k]} = {at:.3f} m, step {fields.step} (t = {fields.time_s / per:.3g} {unit})")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def default_sections(fields) -> list[str]:
    """Through the middle of the patch: a vertical cut across the wall (x = mid) and a
    horizontal one (y = mid)."""
    mx = fields.axis(0)[len(fields.axis(0)) // 2]
    my = fields.axis(1)[len(fields.axis(1)) // 2]
    return [f"x={mx:.4f}", f"y={my:.4f}"]


def field_files(run_dir: Path) -> list[Path]:
    return sorted((run_dir / "fields").glob("[0-9]*.vti"))


def plot_run(run_dir: str | Path, out: str | Path | None = None, sections: list[str] | None = None, frame: str = "last") -> PlotResult:
    """Writes ``stats.png`` and one ``section_<plane>_<step>.png`` per plane; returns what
    was written and the columns or inputs skipped."""
    from deepweather import _core

    run_dir = Path(run_dir)
    if not (run_dir / "stats.csv").exists():
        raise FileNotFoundError(f"{run_dir}: no stats.csv (not a run folder?)")
    out = Path(out) if out else run_dir / "plots"
    res = PlotResult()
    png, skipped = plot_stats(run_dir, out / "stats.png")
    res.written.append(png)
    res.skipped += skipped
    files = field_files(run_dir)
    if not files:
        res.skipped.append("cross-sections (no fields/*.vti in the run folder)")
        return res
    from deepweather.fields import read_vti

    chosen = select_frames(files, frame)
    looks = {name: (rgb,) for name, rgb, _, _ in _core.material_looks()}
    for f in chosen:
        fields = read_vti(f)
        for spec in sections or default_sections(fields):
            parse_plane(spec)
            tag = spec.replace("=", "").replace(" ", "")
            res.written.append(plot_section(fields, spec, out / f"section_{tag}_{f.stem}.png", looks))
    return res


def select_frames(files: list[Path], frame: str) -> list[Path]:
    """``last``, ``all`` or a step number → the matching files (by their NNNNNN stem)."""
    if frame == "all":
        return files
    if frame == "last":
        return files[-1:]
    try:
        n = int(frame)
    except ValueError:
        raise ValueError(f"--frame {frame}: expected a step number, last or all") from None
    match = [f for f in files if int(f.stem.split(".")[0]) == n]
    if not match:
        steps = ", ".join(str(int(f.stem.split(".")[0])) for f in files)
        raise ValueError(f"--frame {frame}: no snapshot at step {n}; snapshots: {steps}")
    return match


def _srgb(rgb) -> list[float]:
    """Linear RGB (glTF base colour) → sRGB for display."""
    c = np.clip(np.asarray(rgb, float), 0, 1)
    return list(np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055))
