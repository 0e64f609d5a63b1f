"""Running a scene into an output folder, and resuming it (the ``run`` and ``resume`` commands).

Layout of ``DIR``:

- ``scene.toml`` — the fully resolved scene of the run (seed and total steps included);
- ``frames/NNNNNN.glb`` — the voxel surface mesh at each snapshot (Y-up, exterior +Z);
- ``stats.csv`` — one row per step (the initial state is step 0);
- ``checkpoint.ckpt`` — the last checkpoint (every ``simulation.checkpoint_every`` steps, on
  interrupt and at the end);
- ``summary.json`` — totals and timings of the run.

Every file appears complete or not at all: it is written aside and renamed into place.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import shutil
import signal
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from deepweather import _core, __version__
from deepweather._core import CheckpointError, OutputError
from deepweather.scene import Scene
from deepweather.simulation import MATERIALS, STAGES, Simulation

CHECKPOINT = "checkpoint.ckpt"


class Interrupted(Exception):
    """A run stopped by SIGINT/SIGTERM after writing a checkpoint."""

    def __init__(self, out: Path, step: int):
        super().__init__(f"interrupted at step {step}; checkpoint written. Continue with: deepweather resume {out}")
        self.out, self.step = out, step


def frame_path(out: Path, step: int, suffix: str = ".glb") -> Path:
    return out / "frames" / f"{step:06d}{suffix}"


def replace_atomic(tmp: Path, final: Path) -> None:
    os.replace(tmp, final)


def write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_snapshot(sim: Simulation, out: Path) -> list[str]:
    """Writes the outputs of one snapshot; returns the paths written (relative to ``out``)."""
    final = frame_path(out, sim.step_index)
    tmp = final.with_name(f".{final.name}.part")
    sim.export_glb(tmp)
    os.replace(tmp, final)
    return [str(final.relative_to(out))]


def _with(scene: Scene, overrides: list[tuple[str, str]]) -> Scene:
    if not overrides:
        return scene
    core = _core.Scene.from_toml_bytes(scene.to_toml().encode(), overrides)
    return Scene(core, scene.source)


def _is_empty(path: Path) -> bool:
    return not path.exists() or (path.is_dir() and not any(path.iterdir()))


def run(
    scene: Scene,
    out: str | Path,
    steps: int | None = None,
    seed: int | None = None,
    threads: int | None = None,
    progress: bool = True,
    console: Console | None = None,
    overwrite: bool = False,
) -> dict:
    """Simulates ``scene`` for ``steps`` (default: the scene's) into ``out``; returns the summary.

    Refuses a non-empty ``out`` unless ``overwrite``. Nothing is written before the scene has
    been generated successfully.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if not _is_empty(out) and not overwrite:
        raise OutputError(f"{out}: folder is not empty; pass --overwrite to replace it, or `deepweather resume {out}` to continue its run")
    overrides = []
    if seed is not None:
        overrides.append(("simulation.seed", str(int(seed))))
    if steps is not None:
        overrides.append(("simulation.steps", str(int(steps))))
    scene = _with(scene, overrides)
    sim = Simulation(scene, threads=threads)  # fails before any output is written
    if out.exists() and overwrite:
        shutil.rmtree(out)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "scene.toml", f"# Resolved scene of a deepweather {__version__} run (source: {scene.source}).\n" + scene.to_toml())
    with open(out / "stats.csv", "w", newline="") as f:
        row = sim.stats()
        w = csv.writer(f)
        w.writerow(row.keys())
        w.writerow(_fmt(row.values()))
    frames = write_snapshot(sim, out)
    return _drive(sim, scene, out, scene.steps, frames, progress, console, generate_s=sim.generate_s)


def resume(out: str | Path, steps: int | None = None, threads: int | None = None, progress: bool = True, console: Console | None = None) -> dict:
    """Continues the run in ``out`` from its last checkpoint up to ``steps`` in total (default:
    the run's ``simulation.steps``). The result is bit-identical to an uninterrupted run."""
    out = Path(out)
    if not (out / "scene.toml").exists():
        raise OutputError(f"{out}: not a run folder (no scene.toml)")
    scene = Scene.from_toml(out / "scene.toml")
    if not (out / CHECKPOINT).exists():
        raise CheckpointError(f"{out / CHECKPOINT}: no checkpoint to resume from (was simulation.checkpoint_every = 0?)")
    if steps is not None:
        scene = _with(scene, [("simulation.steps", str(int(steps)))])
        write_text_atomic(out / "scene.toml", f"# Resolved scene of a deepweather {__version__} run (resumed).\n" + scene.to_toml())
    sim = Simulation.from_checkpoint(scene, out / CHECKPOINT, threads=threads)
    # Keep the stats up to the checkpoint, drop what came after it.
    rows = list(csv.reader(open(out / "stats.csv", newline=""))) if (out / "stats.csv").exists() else []
    header, body = (rows[0], rows[1:]) if rows else (list(sim.stats().keys()), [])
    body = [r for r in body if r and int(float(r[0])) <= sim.step_index]
    tmp = out / ".stats.csv.part"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(body)
    os.replace(tmp, out / "stats.csv")
    frames = sorted(str(p.relative_to(out)) for p in (out / "frames").glob("[0-9]*.glb") if int(p.name[:6]) <= sim.step_index)
    return _drive(sim, scene, out, scene.steps, frames, progress, console, generate_s=0.0)


def _drive(sim: Simulation, scene: Scene, out: Path, total: int, frames: list[str], progress: bool, console: Console | None, generate_s: float) -> dict:
    console = console or Console(stderr=True)
    every = max(1, scene.snapshot_every)
    ckpt_every = _checkpoint_every(scene)
    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum

    handlers = {}
    for s in (signal.SIGINT, signal.SIGTERM):
        try:
            handlers[s] = signal.signal(s, on_signal)
        except ValueError:  # not the main thread
            pass
    t_start = time.perf_counter()
    step_ms: list[float] = []
    start_step = sim.step_index
    try:
        with open(out / "stats.csv", "a", newline="") as f:
            writer = csv.writer(f)
            bar = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                TimeElapsedColumn(), TimeRemainingColumn(), console=console, disable=not progress,
            )
            with bar:
                task = bar.add_task(str(scene.source), total=total, completed=sim.step_index, rate="")
                t_last = time.perf_counter()
                while sim.step_index < total:
                    if stop["signal"] is not None:
                        f.flush()
                        sim.save_checkpoint(out / CHECKPOINT)
                        raise Interrupted(out, sim.step_index)
                    t0 = time.perf_counter()
                    sim.step(1)
                    step_ms.append((time.perf_counter() - t0) * 1000.0)
                    writer.writerow(_fmt(sim.stats().values()))
                    k = sim.step_index
                    if k % every == 0 or k == total:
                        frames += write_snapshot(sim, out)
                    if ckpt_every and k % ckpt_every == 0:
                        f.flush()
                        sim.save_checkpoint(out / CHECKPOINT)
                    now = time.perf_counter()
                    if now - t_last > 0.2 or k == total:
                        done = k - start_step
                        bar.update(task, completed=k, rate=f"{done / max(now - t_start, 1e-9):,.0f} steps/s")
                        t_last = now
            f.flush()
        sim.save_checkpoint(out / CHECKPOINT)
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    wall = time.perf_counter() - t_start
    final = sim.stats()
    summary = {
        "deepweather": __version__,
        "scene": scene.source,
        "seed": scene.seed,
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
        "generate_s": generate_s,
        "wall_s": wall,
        "steps_per_s": len(step_ms) / max(sum(step_ms) / 1000.0, 1e-9) if step_ms else None,
        "median_step_ms": sorted(step_ms)[len(step_ms) // 2] if step_ms else None,
        "stage_s": sim.stage_seconds(),
        "final": final,
        "frames": frames,
        "digest": sim.digest(),
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _checkpoint_every(scene: Scene) -> int:
    import tomllib

    return int(tomllib.loads(scene.to_toml()).get("simulation", {}).get("checkpoint_every", 0))


def _fmt(values) -> list[str]:
    out = []
    for v in values:
        if float(v).is_integer() and abs(v) < 1e15:
            out.append(str(int(v)))
        else:
            out.append(repr(float(v)))
    return out


__all__ = ["run", "resume", "write_snapshot", "frame_path", "Interrupted", "STAGES"]
