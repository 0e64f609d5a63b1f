"""The ``deepweather`` command line: ``run``, ``info``, ``presets``.

Every command accepts a scene file or a preset name and repeatable ``--set KEY=VALUE``
overrides. Bad input prints one line naming the problem and exits with status 2.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from deepweather import _core
from deepweather._core import DeepweatherError
from deepweather.run import Interrupted
from deepweather.scene import Scene, parse_overrides

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="deepweather — deep weathering of building walls (rain, rust, ice, cracks, falls).",
)
out_console = Console()
err_console = Console(stderr=True)

SceneArg = typer.Argument(..., metavar="SCENE_OR_PRESET", help="A scene .toml file or a preset name (see `deepweather presets`).")
SetOpt = typer.Option(None, "--set", metavar="KEY=VALUE", help="Override a scene field by its dotted key path, e.g. simulation.dt=0.5 (repeatable).")


def fail(message: str, code: int = 2) -> None:
    """Prints one line to stderr and exits."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def handles_errors(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except DeepweatherError as e:
            fail(str(e.args[0]) if e.args else str(e))
        except Interrupted as e:
            fail(str(e), 130)
        except KeyboardInterrupt:
            fail("interrupted", 130)

    return wrapper


def load_scene(scene: str, sets: Optional[List[str]]) -> Scene:
    return Scene.load(scene, parse_overrides(sets))


@app.command()
@handles_errors
def run(
    scene: str = SceneArg,
    out: Path = typer.Option(..., "--out", "-o", help="Output folder."),
    steps: Optional[int] = typer.Option(None, "--steps", min=0, help="Steps to run (default: the scene's simulation.steps)."),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, help="Seed (default: the scene's simulation.seed)."),
    threads: Optional[int] = typer.Option(None, "--threads", min=0, help="Worker threads (0 = all cores); results do not depend on it."),
    set_: Optional[List[str]] = SetOpt,
    digest: bool = typer.Option(False, "--digest", help="Print the final state digest as the last line."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a non-empty output folder."),
):
    """Simulate a scene into an output folder (frames, stats.csv, checkpoint, summary.json)."""
    from deepweather.run import run as run_scene

    s = load_scene(scene, set_)
    summary = run_scene(s, out, steps=steps, seed=seed, threads=threads, progress=not quiet, console=err_console, overwrite=overwrite)
    report(summary, out, digest)


@app.command()
@handles_errors
def resume(
    out: Path = typer.Argument(..., metavar="DIR", help="The output folder of an interrupted run."),
    steps: Optional[int] = typer.Option(None, "--steps", min=0, help="Steps in total (default: the run's simulation.steps)."),
    threads: Optional[int] = typer.Option(None, "--threads", min=0),
    digest: bool = typer.Option(False, "--digest", help="Print the final state digest as the last line."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
):
    """Continue a run from its last checkpoint (bit-identical to an uninterrupted run)."""
    from deepweather.run import resume as resume_run

    summary = resume_run(out, steps=steps, threads=threads, progress=not quiet, console=err_console)
    report(summary, out, digest)


def report(summary: dict, out: Path, digest: bool) -> None:
    f = summary["final"]
    out_console.print(
        f"{summary['steps']} steps ({summary['simulated_time_h']:.2f} h simulated) in {summary['wall_s']:.1f} s; "
        f"{int(f['springs_broken'])} springs broken, {int(f['fallen_voxels'])} voxels fallen",
        highlight=False,
    )
    out_console.print(f"results in {Path(out).resolve()}", highlight=False, markup=False)
    if digest:
        print(summary["digest"])


@app.command()
@handles_errors
def info(
    scene: str = SceneArg,
    set_: Optional[List[str]] = SetOpt,
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    threads: Optional[int] = typer.Option(None, "--threads", min=0),
):
    """Voxel counts per material, spring count and memory of a scene."""
    from deepweather.simulation import MATERIALS, Simulation

    s = load_scene(scene, set_)
    sim = Simulation(s, threads=threads)
    counts = {m: n for m, n in sim.voxel_counts().items() if n}
    nx, ny, nz, margin = s.lattice_dims
    data = {
        "scene": s.source,
        "description": s.description,
        "h_m": s.h,
        "lattice": {"nx": nx, "ny": ny, "nz": nz, "air_margin": margin},
        "voxels": sim.voxel_count,
        "voxels_per_material": counts,
        "bricks": sim.bricks,
        "springs": sim.spring_count,
        "memory_estimate_mb": s.memory_estimate_bytes() / 1e6,
        "bytes_per_voxel": sim.bytes_per_voxel,
        "generate_s": sim.generate_s,
    }
    if as_json:
        print(json.dumps(data))
        return
    out_console.print(f"[bold]{escape(s.source)}[/] — {escape(s.description)}", highlight=False)
    t = Table()
    t.add_column("material")
    t.add_column("voxels", justify="right")
    for m in MATERIALS:
        if m in counts:
            t.add_row(m, f"{counts[m]:,}")
    t.add_row("[bold]total", f"[bold]{sim.voxel_count:,}")
    out_console.print(t)
    out_console.print(
        f"lattice {nx}×{ny}×{nz} (+{margin} air) of h = {s.h * 1000:g} mm; {sim.bricks} bricks; {sim.spring_count:,} springs; "
        f"memory ≈ {data['memory_estimate_mb']:.0f} MB ({sim.bytes_per_voxel:.0f} B/voxel); generated in {sim.generate_s:.2f} s",
        highlight=False,
    )


@app.command()
@handles_errors
def preview(
    target: Path = typer.Argument(..., help="A run folder (its last frame) or a .glb file."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="PNG to write (default: next to the frame)."),
    size: str = typer.Option("1024x1024", "--size", help="WxH pixels."),
):
    """A quick-look PNG of a frame (orthographic, no Blender needed)."""
    from deepweather.preview import render_glb

    if target.is_dir():
        frames = sorted((target / "frames").glob("[0-9]*[0-9].glb"))
        if not frames:
            fail(f"{target}: no frames/NNNNNN.glb in this folder")
        glb = frames[-1]
    elif target.suffix == ".glb" and target.exists():
        glb = target
    else:
        fail(f"{target}: not a run folder or .glb file")
    try:
        w, h = (int(x) for x in size.lower().split("x"))
        assert 16 <= w <= 8192 and 16 <= h <= 8192
    except (ValueError, AssertionError):
        fail(f"--size {size}: expected WxH with each 16–8192, e.g. 1024x768")
    png = out or glb.with_suffix(".png")
    render_glb(glb, png, size=(w, h))
    out_console.print(f"wrote {png}", highlight=False, markup=False)


from deepweather.facade import register as _register_facade  # noqa: E402  (dask is imported only when run)

_register_facade(app, handles_errors, SceneArg, SetOpt)


@app.command()
def presets():
    """List the presets, one line each."""
    for name, desc in _core.presets():
        print(f"{name:18s} {desc}")


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
