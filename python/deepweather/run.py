"""Running a scene into an output folder: frames, stats, summary (the ``run`` command).

Layout of ``DIR``:

- ``scene.toml`` — the fully resolved scene (every default written out);
- ``frames/NNNNNN.glb`` — the voxel surface mesh at each snapshot (Y-up, exterior +Z);
- ``frames/NNNNNN.smooth.glb`` — the smoothed mesh at each snapshot (``meshes.py``);
- ``frames/NNNNNN.fallen.glb`` — the fallen pieces where they lie, once something has fallen;
- ``fields/NNNNNN.vti`` — saturation, material, displacement, damage per cell (``fields.py``);
- ``stats.csv`` — one row per step (the initial state is step 0);
- ``summary.json`` — totals and timings of the run.
"""

from __future__ import annotations

import csv
import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from deepweather import __version__
from deepweather.scene import Scene
from deepweather.simulation import MATERIALS, STAGES, Simulation


def frame_path(out: Path, step: int, suffix: str = ".glb") -> Path:
    return out / "frames" / f"{step:06d}{suffix}"


@dataclass
class SnapshotOutputs:
    """Which outputs a snapshot writes besides the voxel GLB; ``skipped`` collects the ones
    left out for a missing optional package (reported once in summary.json)."""

    smooth: bool = True
    mesh: "object | None" = None  # meshes.MeshOptions; None = its defaults
    fields: bool = True
    skipped: dict = field(default_factory=dict)


def write_snapshot(sim: Simulation, out: Path, outputs: SnapshotOutputs | None = None) -> list[str]:
    """Writes the outputs of one snapshot; returns the paths written (relative to ``out``)."""
    outputs = outputs or SnapshotOutputs()
    written = []
    p = frame_path(out, sim.step_index)
    sim.export_glb(p)
    written.append(str(p.relative_to(out)))
    if outputs.smooth:
        from deepweather import meshes

        missing = meshes.missing_dependencies()
        if missing:
            outputs.skipped["smooth"] = f"needs {', '.join(missing)}: pip install 'deepweather[outputs]'"
        else:
            q = frame_path(out, sim.step_index, ".smooth.glb")
            meshes.export_smooth_glb(sim, q, outputs.mesh or meshes.MeshOptions())
            written.append(str(q.relative_to(out)))
            q = frame_path(out, sim.step_index, ".fallen.glb")
            if meshes.export_fallen_glb(sim, q, outputs.mesh or meshes.MeshOptions()):
                written.append(str(q.relative_to(out)))
    if outputs.fields:
        import importlib.util

        if importlib.util.find_spec("vtk") is None:
            outputs.skipped["fields"] = "needs vtk: pip install 'deepweather[outputs]'"
        else:
            from deepweather.fields import write_vti

            q = out / "fields" / f"{sim.step_index:06d}.vti"
            q.parent.mkdir(exist_ok=True)
            write_vti(sim, q)
            written.append(str(q.relative_to(out)))
    return written


def run(
    scene: Scene,
    out: str | Path,
    steps: int | None = None,
    seed: int | None = None,
    threads: int | None = None,
    progress: bool = True,
    console: Console | None = None,
    outputs: SnapshotOutputs | None = None,
) -> dict:
    """Simulates ``scene`` for ``steps`` (default: the scene's) into ``out``; returns the summary."""
    console = console or Console(stderr=True)
    steps = scene.steps if steps is None else int(steps)
    t_start = time.perf_counter()
    sim = Simulation(scene, seed=seed, threads=threads)  # fails before any output is written
    out = Path(out)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    (out / "scene.toml").write_text(
        f"# Resolved scene of a deepweather {__version__} run (source: {scene.source}, seed {sim.scene.seed if seed is None else seed}).\n"
        + scene.to_toml()
    )
    every = max(1, scene.snapshot_every)
    outputs = outputs or SnapshotOutputs()
    frames = write_snapshot(sim, out, outputs)
    step_ms = []
    with open(out / "stats.csv", "w", newline="") as f:
        row = sim.stats()
        writer = csv.writer(f)
        writer.writerow(row.keys())
        writer.writerow(_fmt(row.values()))
        bar = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            disable=not progress,
            transient=False,
        )
        with bar:
            task = bar.add_task(f"{scene.source}", total=steps, rate="")
            t_last = time.perf_counter()
            for i in range(steps):
                t0 = time.perf_counter()
                sim.step(1)
                step_ms.append((time.perf_counter() - t0) * 1000.0)
                writer.writerow(_fmt(sim.stats().values()))
                if sim.step_index % every == 0 or i + 1 == steps:
                    frames += write_snapshot(sim, out, outputs)
                now = time.perf_counter()
                if now - t_last > 0.2 or i + 1 == steps:
                    rate = (i + 1) / max(now - t_start, 1e-9)
                    bar.update(task, completed=i + 1, rate=f"{rate:,.0f} steps/s")
                    t_last = now
    wall = time.perf_counter() - t_start
    final = sim.stats()
    summary = {
        "deepweather": __version__,
        "scene": scene.source,
        "seed": sim.scene.seed if seed is None else seed,
        "threads": sim.threads,
        "steps": sim.step_index,
        "dt_s": scene.dt,
        "simulated_time_s": sim.time,
        "simulated_time_h": sim.time / 3600.0,
        "voxels_initial": sim.initial_voxel_count,
        "voxels": {m: int(final[f"voxels_{m}"]) for m in MATERIALS if final[f"voxels_{m}"] > 0},
        "springs_intact": int(final["springs_intact"]),
        "bricks": sim.bricks,
        "lattice": list(sim.lattice_dims),
        "bytes_per_voxel": sim.bytes_per_voxel,
        "generate_s": sim.generate_s,
        "wall_s": wall,
        "steps_per_s": sim.step_index / max(sum(step_ms) / 1000.0, 1e-9) if step_ms else None,
        "median_step_ms": sorted(step_ms)[len(step_ms) // 2] if step_ms else None,
        "stage_s": sim.stage_seconds(),
        "final": final,
        "frames": frames,
        "outputs_skipped": outputs.skipped,
        "digest": sim.digest(),
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _fmt(values) -> list[str]:
    out = []
    for v in values:
        if float(v).is_integer() and abs(v) < 1e15:
            out.append(str(int(v)))
        else:
            out.append(repr(float(v)))
    return out


__all__ = ["run", "write_snapshot", "frame_path", "SnapshotOutputs", "STAGES"]
