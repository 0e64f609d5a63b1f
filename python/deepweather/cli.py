"""The ``deepweather`` command line: ``run``, ``resume``, ``info``, ``presets``, ``preview``,
``bench``, ``plot``, ``render``, ``view``, ``blender build-extension``, ``building``.

Every command accepts a scene file or a preset name and repeatable ``--set KEY=VALUE``
overrides. Bad input prints one line naming the problem and exits with status 2; a run
stopped by a non-finite value (``NumericalError``) exits with status 3; an interrupted one
with 130.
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
from deepweather._core import DeepweatherError, NumericalError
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
        except NumericalError as e:
            fail(str(e.args[0]), 3)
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
    smooth: bool = typer.Option(True, "--smooth/--no-smooth", help="Write frames/NNNNNN.smooth.glb (marching cubes + smoothing)."),
    smooth_iterations: int = typer.Option(10, "--smooth-iterations", min=0, help="Taubin smoothing iterations of the smooth mesh."),
    decimate: Optional[float] = typer.Option(None, "--decimate", min=0.0, max=1.0, help="Keep this fraction of the smooth mesh's faces (quadric decimation)."),
    fields: bool = typer.Option(True, "--fields/--no-fields", help="Write fields/NNNNNN.vti (saturation, material, displacement, damage)."),
):
    """Simulate a scene into an output folder (frames, fields, stats.csv, checkpoint, summary.json)."""
    from deepweather.run import SnapshotOutputs, run as run_scene

    s = load_scene(scene, set_)
    outputs = SnapshotOutputs(smooth=smooth, fields=fields)
    if smooth:
        from deepweather.meshes import MeshOptions

        outputs.mesh = MeshOptions(smooth_iterations=smooth_iterations, decimate=decimate if decimate and decimate < 1 else None)
    summary = run_scene(
        s, out, steps=steps, seed=seed, threads=threads, progress=not quiet, console=err_console, overwrite=overwrite, outputs=outputs
    )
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
    for what, why in summary.get("outputs_skipped", {}).items():
        err_console.print(f"note: {what} outputs skipped: {why}", highlight=False, markup=False)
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
@handles_errors
def bench(
    scene: str = typer.Argument("standard-wall", metavar="[PRESET]", help="Preset or scene file (default standard-wall)."),
    steps: int = typer.Option(200, "--steps", min=1, help="Steps to time."),
    threads: Optional[int] = typer.Option(None, "--threads", min=0, help="Worker threads (0 = all cores)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    peers: bool = typer.Option(False, "--peers", help="Also time our connected components, marching cubes and continuum moisture step against cc3d, scikit-image and numpy on the same data."),
    bandwidth: bool = typer.Option(False, "--bandwidth", help="Also measure the memory bandwidth (STREAM copy/triad) and each stage's bandwidth floor, and the solver vectors' square root and division (the springs stage's compute floor)."),
    wet: float = typer.Option(1.0, "--wet", min=0.0, max=1.0, help="Fraction of the iron's length (in x) held wet, in (0, 1]: how much rust grows and moves per step (1, the default, is the fixed scenario)."),
    set_: Optional[List[str]] = SetOpt,
):
    """Time a fixed scenario (rust growth, cracking, falls) stage by stage."""
    from deepweather.bench import bandwidth as measure_bandwidth
    from deepweather.bench import bench as run_bench
    from deepweather.bench import divider as measure_divider
    from deepweather.bench import stage_divider_floors_ms, stage_floors_ms, wet_out_of_range

    if (why := wet_out_of_range(wet)) is not None:
        fail(f"--wet {wet}: {why}")
    sc = load_scene(scene, set_)
    r = run_bench(sc, steps=steps, threads=threads, wet=wet)
    bw = None
    if bandwidth:  # after the bench, so that its arrays do not count in peak_rss_mb
        bw = measure_bandwidth(threads)
        r["bandwidth"] = bw
        r["stage_floor_ms"] = stage_floors_ms(r["counters"], r["steps"], bw["triad_gb_s"], r["bytes_per_voxel"] * r["voxels"])
        r["divider"] = measure_divider()
        r["stage_divider_floor_ms"] = stage_divider_floors_ms(r["counters"], r["steps"], r["divider"], r["threads"])
    if peers:
        from deepweather.peers import peers as run_peers

        r["peers"] = run_peers(sc, threads=threads)
    if as_json:
        print(json.dumps(r))
        return
    t = Table(title=f"{r['scene']}: {r['voxels']:,} voxels, {r['springs']:,} springs, {r['threads']} threads, {r['steps']} steps")
    t.add_column("measure")
    t.add_column("value", justify="right")
    t.add_column("memory floor", justify="right")
    t.add_column("divider floor", justify="right")
    fmt = lambda v, f: "–" if v is None else format(v, f)
    floors = r.get("stage_floor_ms", {})
    div_floors = r.get("stage_divider_floor_ms", {})
    t.add_row("steps/s", fmt(r["steps_per_s"], ",.1f"), "")
    t.add_row("median step", fmt(r["median_step_ms"], ".2f") + " ms", "")
    t.add_row("p99 step", fmt(r["p99_step_ms"], ".2f") + " ms", "")
    for s, ms in r["stage_ms"].items():
        t.add_row(f"  {s}", f"{ms:.3f} ms", f"{floors[s]:.3f} ms" if s in floors else "", f"{div_floors[s]:.3f} ms" if s in div_floors else "")
    t.add_row("particles/s (water stage)", fmt(r["particles_per_s"], ",.0f"), "")
    t.add_row("particles/s (whole step)", fmt(r["particles_per_s_of_step"], ",.0f"), "")
    t.add_row("spring updates/s (springs stage)", fmt(r["spring_updates_per_s"], ",.3g"), "")
    t.add_row("spring updates/s (whole step)", fmt(r["spring_updates_per_s_of_step"], ",.3g"), "")
    t.add_row("generation", f"{r['generate_s']:.2f} s", "")
    t.add_row("peak memory", f"{r['peak_rss_mb']:.0f} MB", "")
    t.add_row("bytes/voxel", f"{r['bytes_per_voxel']:.1f}", "")
    t.add_row("machine (solver build)", f"{r['machine']['cpu']} ({r['machine']['solver_isa']})", "")
    if bw:
        t.add_row("bandwidth (triad / copy)", f"{bw['triad_gb_s']:.1f} / {bw['copy_gb_s']:.1f} GB/s", "")
        d = r["divider"]
        t.add_row(f"square root / division ({d['lanes']} lanes)", f"{d['sqrt_ns_per_lane']:.3f} / {d['div_ns_per_lane']:.3f} ns a lane", "")
    out_console.print(t)
    if peers:
        p = Table(title="peers (same run, same data): ratio = peer time / our time")
        for c in ("stage", "ours", "peer", "ratio", "same answer", "peer is"):
            p.add_column(c, justify="right" if c in ("ours", "peer", "ratio") else "left")
        for row in r["peers"]:
            p.add_row(row["stage"], f"{row['ours_ms']:.2f} ms", f"{row['peer_ms']:.2f} ms", f"{row['ratio']:.1f}×", "yes" if row["agree"] else "NO", row["peer"])
        out_console.print(p)


# `deepweather building` lives with its logic in building.py (issue #7).
from deepweather.building import command as _building_command  # noqa: E402

app.command("building")(handles_errors(_building_command))


@app.command()
@handles_errors
def plot(
    run_dir: Path = typer.Argument(..., metavar="DIR", help="A run folder."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for the PNGs (default DIR/plots)."),
    section: Optional[List[str]] = typer.Option(None, "--section", metavar="AXIS=M", help="A cross-section plane in metres, patch axes: x=0.45, y=0.3 or z=0.02 (repeatable; default x and y through the middle)."),
    frame: str = typer.Option("last", "--frame", help="Snapshot for the cross-sections: a step number, last or all."),
):
    """PNGs of the stats over time and cross-sections by material, saturation and displacement."""
    from deepweather.plot import parse_plane, plot_run

    if not (run_dir / "stats.csv").exists():
        fail(f"{run_dir}: not a run folder (no stats.csv)")
    try:
        for spec in section or []:
            parse_plane(spec)
        res = plot_run(run_dir, out, section or None, frame)
    except (ValueError, FileNotFoundError) as e:
        fail(str(e))
    for p in res.written:
        out_console.print(f"wrote {p}", highlight=False)
    for s in res.skipped:
        err_console.print(f"skipped: {s}", highlight=False, markup=False)


def parse_size(size: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in size.lower().split("x"))
        assert 16 <= w <= 8192 and 16 <= h <= 8192
    except (ValueError, AssertionError):
        fail(f"--size {size}: expected WxH with each 16–8192, e.g. 1024x768")
    return w, h


@app.command()
@handles_errors
def render(
    run_dir: Path = typer.Argument(..., metavar="DIR", help="A run folder."),
    frame: str = typer.Option("last", "--frame", help="A step number, last or all."),
    samples: int = typer.Option(32, "--samples", min=1, max=4096, help="Cycles samples per pixel."),
    size: str = typer.Option("960x720", "--size", help="WxH pixels."),
    sequence: bool = typer.Option(False, "--sequence", help="Also a contact sheet of snapshots over time (paper Fig. 2)."),
    voxels: bool = typer.Option(False, "--voxels", help="Render the voxel meshes, not the smoothed ones."),
    hide: Optional[List[str]] = typer.Option(None, "--hide", metavar="MATERIAL", help="Leave a voxel type out, e.g. lime_plaster (repeatable): a cutaway."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for the PNGs (default DIR/renders)."),
):
    """Blender Cycles renders of snapshots (needs bpy: the blender extra)."""
    from deepweather import render as r

    wh = parse_size(size)
    if not (run_dir / "frames").is_dir():
        fail(f"{run_dir}: not a run folder (no frames/)")
    from deepweather.simulation import MATERIALS

    if hide and voxels:
        fail("--hide needs the smoothed meshes (closed per material); the voxel GLB has no faces between materials — drop --voxels")
    for m in hide or []:
        if m not in MATERIALS:
            fail(f"--hide {m}: unknown material; known: {', '.join(MATERIALS)}")
    if not r.have_bpy():
        fail(r.INSTALL_HINT)
    from rich.progress import Progress

    with Progress(console=err_console, transient=True) as bar:
        task = bar.add_task("rendering", total=None)
        try:
            written = r.render_run(run_dir, frame, samples, wh, sequence, out, voxels,
                                   progress=lambda i, n: bar.update(task, completed=i, total=n), hide=tuple(hide or ()))
        except (ValueError, FileNotFoundError) as e:
            fail(str(e))
    for p in written:
        out_console.print(f"wrote {p}", highlight=False)


@app.command()
@handles_errors
def view(
    run_dir: Path = typer.Argument(..., metavar="DIR", help="A run folder."),
    port: int = typer.Option(8080, "--port", min=1, max=65535, help="Port on 127.0.0.1."),
    voxels: bool = typer.Option(False, "--voxels", help="Show the voxel meshes, not the smoothed ones."),
):
    """A browser viewer (viser) with a time slider over the snapshots."""
    from deepweather import viewer

    if not (run_dir / "frames").is_dir():
        fail(f"{run_dir}: not a run folder (no frames/)")
    if not viewer.have_viser():
        fail(viewer.INSTALL_HINT)
    try:
        v = viewer.Viewer(run_dir, port=port, prefer_smooth=not voxels)
    except (ValueError, FileNotFoundError, OSError) as e:
        fail(str(e))
    out_console.print(f"viewer on http://127.0.0.1:{v.port} — Ctrl-C stops it", highlight=False)
    v.serve_forever()


blender_app = typer.Typer(no_args_is_help=True, help="The Blender add-on.")
app.add_typer(blender_app, name="blender")


@blender_app.command("build-extension")
@handles_errors
def blender_build_extension(
    out: Path = typer.Option(Path("dist"), "--out", "-o", help="Folder for the extension zip."),
    wheel: Optional[List[Path]] = typer.Option(None, "--wheel", help="Wheels to bundle (default: build deepweather's for this platform)."),
):
    """Write a Blender 4.2+ extension zip (manifest, add-on, bundled wheels)."""
    from deepweather.blender import build

    try:
        z = build.build_extension(out, wheels=wheel or None, console=err_console)
    except (ValueError, FileNotFoundError, OSError, RuntimeError) as e:
        fail(str(e))
    out_console.print(f"wrote {z}", highlight=False)


@app.command()
@handles_errors
def calibrate(
    material: str = typer.Argument(..., help="A material name, e.g. brick, lime_plaster, concrete."),
    scene: Optional[str] = typer.Option(None, "--scene", help="Take the material parameters and h from this scene or preset."),
    set_: Optional[List[str]] = SetOpt,
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """Particle parameters and D₀ derived from S, θ_s, B, and the sorptivity each mode achieves."""
    from deepweather.moisture import calibrate_report, format_calibration

    _check_material(material)
    s = load_scene(scene, set_) if scene else (load_scene("small-wall", set_) if set_ else None)
    report_ = calibrate_report(material, s)
    print(json.dumps(report_) if as_json else format_calibration(report_))


validate_app = typer.Typer(help="Validation experiments.", no_args_is_help=True)
app.add_typer(validate_app, name="validate")


@validate_app.command("moisture")
@handles_errors
def validate_moisture_cmd(
    material: str = typer.Option("lime_plaster", "--material", help="Material of the column."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (profiles.csv, uptake.csv, summary.json, profiles.png)."),
    scene: Optional[str] = typer.Option(None, "--scene", help="Take the material parameters from this scene or preset."),
    set_: Optional[List[str]] = SetOpt,
):
    """Ponded-face uptake of a column in both transport modes (paper Fig. 7, with numbers)."""
    from deepweather.moisture import validate_moisture

    _check_material(material)
    s = load_scene(scene, set_) if scene else None
    summary = validate_moisture(material, out, scene=s)
    keys = [k for k in summary if k != "files"]
    for k in keys:
        out_console.print(f"{k:28s} {summary[k]}", highlight=False, markup=False)
    out_console.print(f"results in {Path(out).resolve()}", highlight=False, markup=False)


def _check_material(name: str) -> None:
    if name not in _core.material_names() and name != "plaster":
        fail(f"{name}: unknown material; known: {', '.join(_core.material_names())}")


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
