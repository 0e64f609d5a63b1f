"""Running a scene into an output folder, and resuming it (the ``run`` and ``resume`` commands).

Layout of ``DIR``:

- ``scene.toml`` — the fully resolved scene of the run (seed and total steps included);
- ``frames/NNNNNN.glb`` — the voxel surface mesh at each snapshot (Y-up, exterior +Z);
- ``frames/NNNNNN.smooth.glb`` — the smoothed mesh at each snapshot (``meshes.py``);
- ``frames/NNNNNN.fallen.glb`` — the fallen pieces where they lie, once something has fallen;
- ``frames/NNNNNN.cracks.ply`` — the cracks as polylines;
- ``fields/NNNNNN.vti`` — saturation, material, displacement, damage per cell (``fields.py``);
- ``stats.csv`` — one row per step (the initial state is step 0);
- ``checkpoint.ckpt`` — the last checkpoint (every ``simulation.checkpoint_every`` steps, on
  interrupt and at the end; never of a state in which a non-finite value was caught);
- ``fallen/piece_NNNN.glb`` — each fallen piece where it fell from, written in the step it fell;
- ``summary.json`` — totals and timings of the run (the stages' seconds in ``stage_s``, the
  work around the steps, i.e. the stats rows, snapshots, fallen pieces' files and
  checkpoints, in ``outputs_s``), the process's peak resident memory (``peak_rss_mb``: a
  resumed run's since it resumed) beside the simulation's estimate (``memory_estimate_mb``,
  the one checked before generating; snapshot outputs come on top), both in MiB, and each
  fallen piece's step, time and file.
- ``animation.glb``, ``animation.usdc`` — with ``simulation.animate_falls``: the run as one
  animation, wall snapshots and falling pieces (``animation.py``).

Every file appears complete or not at all: it is written aside and renamed into place.

A stage that produces a non-finite value stops the run with :class:`NumericalError` (stage,
step, voxel, material, the parameters to look at); ``stats.csv`` ends with that step's row and
the last good checkpoint stays. Test hook: ``DEEPWEATHER_TEST_NONFINITE=STAGE:STEP`` makes the
run write a NaN where ``STAGE`` writes, in the first step ≥ ``STEP`` (0-based) it writes
something (``Simulation._inject_nonfinite``), to test that path end to end.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import shutil
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from deepweather import _core, __version__
from deepweather.bench import peak_rss_mb
from deepweather._core import CheckpointError, DeepweatherError, NumericalError, OutputError
from deepweather.scene import Scene
from deepweather.simulation import MATERIALS, STAGES, Simulation

CHECKPOINT = "checkpoint.ckpt"
FAULT_ENV = "DEEPWEATHER_TEST_NONFINITE"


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


@dataclass
class SnapshotOutputs:
    """Which outputs a snapshot writes besides the voxel GLB; ``skipped`` collects the ones
    left out for a missing optional package (reported once in summary.json)."""

    smooth: bool = True
    mesh: "object | None" = None  # meshes.MeshOptions; None = its defaults
    fields: bool = True
    skipped: dict = field(default_factory=dict)


def _atomic(final: Path, write) -> bool:
    """Calls ``write(tmp)`` and renames ``tmp`` to ``final``; returns what ``write`` returned
    (a falsy value means nothing was written)."""
    # Keep the suffix: writers choose the format by it.
    tmp = final.with_name(f".{final.name[: len(final.name) - len(final.suffix)]}.part{final.suffix}")
    wrote = write(tmp)
    if wrote is False:
        tmp.unlink(missing_ok=True)
        return False
    os.replace(tmp, final)
    return True


def write_snapshot(sim: Simulation, out: Path, outputs: SnapshotOutputs | None = None) -> list[str]:
    """Writes the outputs of one snapshot, each complete or not at all; returns the paths
    written (relative to ``out``)."""
    outputs = outputs or SnapshotOutputs()
    k = sim.step_index
    written = []

    def put(path: Path, write) -> None:
        if _atomic(path, write):
            written.append(str(path.relative_to(out)))

    grid = None

    def voxel_grid():
        """The smoothed meshes' and the fields' splat of the voxels, made once."""
        nonlocal grid
        if grid is None:
            from deepweather import meshes

            grid = meshes.voxel_grid(sim)
        return grid

    put(frame_path(out, k), sim.export_glb)
    if hasattr(sim._core, "export_cracks_ply"):
        put(frame_path(out, k, ".cracks.ply"), lambda p: sim._core.export_cracks_ply(os.fspath(p)))
    if outputs.smooth:
        from deepweather import meshes

        missing = meshes.missing_dependencies()
        if missing:
            outputs.skipped["smooth"] = f"needs {', '.join(missing)}: pip install 'deepweather[outputs]'"
        else:
            opts = outputs.mesh or meshes.MeshOptions()
            put(frame_path(out, k, ".smooth.glb"), lambda p: meshes.export_smooth_glb(sim, p, opts, voxel_grid()))
            put(frame_path(out, k, ".fallen.glb"), lambda p: bool(meshes.export_fallen_glb(sim, p, opts)))
    if outputs.fields:
        import importlib.util

        if importlib.util.find_spec("vtk") is None:
            outputs.skipped["fields"] = "needs vtk: pip install 'deepweather[outputs]'"
        else:
            from deepweather.fields import write_vti

            (out / "fields").mkdir(exist_ok=True)
            put(out / "fields" / f"{k:06d}.vti", lambda p: write_vti(sim, p, voxel_grid()))
    return written


def _with(scene: Scene, overrides: list[tuple[str, str]]) -> Scene:
    if not overrides:
        return scene
    core = _core.Scene.from_toml_bytes(scene.to_toml().encode(), overrides)
    return Scene(core, scene.source)


def _inject_fault(sim: Simulation) -> None:
    """The test hook of ``FAULT_ENV`` (see the module doc)."""
    fault = os.environ.get(FAULT_ENV)
    if fault:
        stage, _, at = fault.partition(":")
        try:
            sim._core._inject_nonfinite(stage, int(at or 0))
        except ValueError as e:
            raise DeepweatherError(f"{FAULT_ENV}={fault}: {e}") from None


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
    outputs: SnapshotOutputs | None = None,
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
    _inject_fault(sim)
    if out.exists() and overwrite:
        shutil.rmtree(out)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "scene.toml", f"# Resolved scene of a deepweather {__version__} run (source: {scene.source}).\n" + scene.to_toml())
    with open(out / "stats.csv", "w", newline="") as f:
        row = sim.stats()
        w = csv.writer(f)
        w.writerow(row.keys())
        w.writerow(_fmt(row.values()))
    outputs = outputs or SnapshotOutputs()
    frames = write_snapshot(sim, out, outputs)
    return _drive(sim, scene, out, scene.steps, frames, progress, console, generate_s=sim.generate_s, outputs=outputs)


def resume(
    out: str | Path,
    steps: int | None = None,
    threads: int | None = None,
    progress: bool = True,
    console: Console | None = None,
    outputs: SnapshotOutputs | None = None,
) -> dict:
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
    _inject_fault(sim)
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
    return _drive(sim, scene, out, scene.steps, frames, progress, console, generate_s=0.0, outputs=outputs or SnapshotOutputs())


def piece_name(piece: int) -> str:
    """File name of fallen piece ``piece`` in ``DIR/fallen``."""
    return f"piece_{piece:04d}.glb"


def write_fallen_pieces(sim: Simulation, out: Path, start: int, end: int, outputs: SnapshotOutputs) -> int:
    """Writes fallen pieces ``start``..``end`` as ``DIR/fallen/piece_NNNN.glb`` (each where it fell
    from, atomically); returns ``end``."""
    folder = out / "fallen"
    folder.mkdir(exist_ok=True)
    for piece in range(start, end):
        _atomic(folder / piece_name(piece), lambda p, piece=piece: sim._core.export_piece_glb(piece, str(p)) or True)
    return end


def _drive(
    sim: Simulation,
    scene: Scene,
    out: Path,
    total: int,
    frames: list[str],
    progress: bool,
    console: Console | None,
    generate_s: float,
    outputs: SnapshotOutputs,
) -> dict:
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
    # Wall-clock seconds of the work around the steps (summary.json's `outputs_s`; like
    # `wall_s`, from here on: a new run's snapshot of step 0 is written before).
    around = dict.fromkeys(("stats_rows", "snapshots", "fallen_pieces", "checkpoints"), 0.0)

    def timed(key: str, since: float) -> float:
        now = time.perf_counter()
        around[key] += now - since
        return now
    start_step = sim.step_index
    # Pieces that fell before the checkpoint were written by the run that made it.
    pieces_written = int(sim.stats()["fallen_pieces"])
    # Step of the checkpoint on disk that belongs to this run (a resumed run starts at one).
    saved = sim.step_index if start_step > 0 else None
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
                    try:
                        sim.step(1)
                    except NumericalError as e:
                        writer.writerow(_fmt(sim.stats().values()))
                        f.flush()
                        raise _stopped(e, out, saved, ckpt_every) from None
                    t1 = time.perf_counter()
                    step_ms.append((t1 - t0) * 1000.0)
                    row = sim.stats()
                    writer.writerow(_fmt(row.values()))
                    t = timed("stats_rows", t1)
                    if int(row["fallen_pieces"]) > pieces_written:
                        pieces_written = write_fallen_pieces(sim, out, pieces_written, int(row["fallen_pieces"]), outputs)
                        t = timed("fallen_pieces", t)
                    k = sim.step_index
                    if k % every == 0 or k == total:
                        frames += write_snapshot(sim, out, outputs)
                        t = timed("snapshots", t)
                    if ckpt_every and k % ckpt_every == 0:
                        f.flush()
                        sim.save_checkpoint(out / CHECKPOINT)
                        saved = k
                        timed("checkpoints", t)
                    now = time.perf_counter()
                    if now - t_last > 0.2 or k == total:
                        done = k - start_step
                        bar.update(task, completed=k, rate=f"{done / max(now - t_start, 1e-9):,.0f} steps/s")
                        t_last = now
            f.flush()
        if saved != sim.step_index:
            t = time.perf_counter()
            sim.save_checkpoint(out / CHECKPOINT)
            timed("checkpoints", t)
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    animation = _write_animation(sim, scene, out, frames, outputs)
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
        "outputs_s": around,
        "peak_rss_mb": peak_rss_mb(),
        "memory_estimate_mb": scene.memory_estimate_bytes() / 2**20,  # MiB, as peak_rss_mb
        "final": final,
        "frames": frames,
        "outputs_skipped": outputs.skipped,
        "fallen_pieces": [
            {
                "id": int(p["id"]),
                "step": int(p["step"]),
                "time_s": float(p["time_s"]),
                "voxels": int(len(p["voxels"])),
                "file": f"fallen/{piece_name(int(p['id']))}",
            }
            for p in sim._core.fallen_pieces()
        ],
        "rigid_s": sim._core.rigid_stage_seconds()[1],
        "fall_dynamics_s": sim._core.fall_dynamics_s,
        "animation": animation,
        "digest": sim.digest(),
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _stopped(e: NumericalError, out: Path, saved: int | None, ckpt_every: int) -> NumericalError:
    """The error that stops a run: the core's message plus what is kept and what to do."""
    message, stage, step, voxel = e.args
    if saved is None:
        kept = f"no checkpoint was written before it (simulation.checkpoint_every = {ckpt_every})"
    else:
        kept = f"the last good checkpoint (step {saved}) is kept in {out / CHECKPOINT} (`deepweather resume {out}` would repeat the failure)"
    return NumericalError(f"{message}. The run stopped; {kept}: change one of these parameters and run again with --overwrite", stage, step, voxel)


def _write_animation(sim: Simulation, scene: Scene, out: Path, frames: list[str], outputs: SnapshotOutputs) -> dict | None:
    """With ``simulation.animate_falls``: ``animation.glb`` and ``animation.usdc`` (usd-core),
    and what summary.json records of them."""
    import re

    from deepweather import animation as anim

    if not anim.animate_falls(scene):
        return None
    voxel_frames = sorted({int(m.group(1)): out / f for f in frames if (m := re.fullmatch(r"frames/(\d{6})\.glb", f))}.items())
    data = anim.collect(sim, voxel_frames)
    written = []
    if _atomic(out / "animation.glb", lambda p: anim.write_gltf(data, p)):
        written.append("animation.glb")
    if anim.have_usd():
        if _atomic(out / "animation.usdc", lambda p: anim.write_usd(data, p)):
            written.append("animation.usdc")
    else:
        outputs.skipped["animation.usdc"] = "needs usd-core: pip install 'deepweather[animation]'"
    tl = data["timeline"]
    pieces = anim.piece_times(data)
    ends = [p["rest_s"] or 0.0 for p in pieces] + [tl.at(tl.steps[-1]) if tl.steps else 0.0]
    return {
        "files": written,
        "seconds_per_step": tl.sps,
        "lead_in_s": tl.lead_in_s,
        "duration_s": max(ends),
        "snapshot_steps": tl.steps,
        "pieces": pieces,
    }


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


__all__ = ["run", "resume", "write_snapshot", "frame_path", "SnapshotOutputs", "Interrupted", "STAGES"]
