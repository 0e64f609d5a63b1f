"""Facade-scale runs: a facade tiled into patches, each tile a task on a Dask cluster.

A facade ``W × H`` is split into ``nx × ny`` tiles of ``w × h`` (``W/w`` and ``H/h`` whole
numbers). Every tile is an ordinary run of the scene (:func:`deepweather.run.run`) with

- ``patch.size = [w, h, thickness]`` and ``patch.origin`` at the tile's place on the facade;
- ``boundary.fixed`` containing ``left``, ``right``, ``bottom``, ``top`` (the seams between
  tiles are fixed, as the junction of a patch with the rest of the building is);
- ``simulation.seed = tile_seed(facade_seed, ix, iy)`` (BLAKE2b, see :func:`tile_seed`);
- every ``climate.phases[k].rain_mm_h`` scaled by the facade exposure map at the tile's
  centre (:class:`Exposure`; more rain at the top and the side edges).

Tiles run as Dask tasks (the Rust core releases the GIL while stepping) on an embedded
``LocalCluster`` (worker processes on 127.0.0.1) or an existing cluster (``--scheduler``);
the output folder must then be on a file system the workers share. Layout of ``DIR``:

- ``facade.json`` — the plan: scene, sizes, grid, seeds, exposure per tile;
- ``scene.toml`` — the resolved facade scene (before tiling);
- ``tiles/TXXX_YYY/`` — the run folder of tile (XXX = column from the left, YYY = row from
  the bottom), exactly as ``deepweather run`` writes it;
- ``facade/NNNNNN.glb`` — the stitched facade mesh per snapshot (tiles translated to their
  place; facade-local, Y-up, metres, exterior at z = 0 facing +Z);
- ``summary.json`` — per-tile digests, timings, workers, memory.

A tile task is idempotent: it runs into ``tiles/.TXXX_YYY.<pid>.<random>.part`` and renames the
folder into place when complete, so a worker that dies mid-tile leaves only a ``.part`` folder
(removed at the end) and the scheduler reruns the tile elsewhere with the same seed and the
same result. ``--resume`` skips every tile whose ``summary.json`` exists and matches the
expected seed, steps and resolved scene.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import socket
import time
import tomllib
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import List, Optional

from rich.console import Console

from deepweather import __version__, _core
from deepweather._core import OutputError, SceneError
from deepweather.run import Interrupted
from deepweather.scene import Scene, _toml_value

TILES = "tiles"
FACADE = "facade"
PLAN = "facade.json"
SEAMS = ("left", "right", "bottom", "top")
MAX_TILES = 100_000
MAX_RAIN_MM_H = 500.0  # the scene's limit on climate.phases[*].rain_mm_h


# ----------------------------------------------------------------------------------------
# Exposure map and seeds


@dataclass(frozen=True)
class Exposure:
    """Facade-level rain exposure: the factor E(u, v) by which a tile's rain is scaled.

    ``u = x/W`` and ``v = y/H`` are the tile centre's position on the facade (0 = left/bottom):

        E(u, v) = base + top · exp(−(1 − v)/l_top) + edge · exp(−min(u, 1 − u)/l_edge)

    By default E = 1 at the top corners, ≈ 0.8 along the top edge, ≈ 0.5 at the bottom corners
    and ≈ 0.3 in the lower middle of a wide facade, the pattern of driving-rain (catch-ratio)
    measurements and CFD on building facades (Blocken & Carmeliet 2004, J. Wind Eng. Ind.
    Aerodyn. 92:1079–1130): the top and the side edges are wetted most. ``uniform`` is E = 1.
    """

    base: float = 0.3
    top: float = 0.5
    edge: float = 0.2
    l_top: float = 0.2
    l_edge: float = 0.1

    def __call__(self, u: float, v: float) -> float:
        if self.top == 0 and self.edge == 0:
            return self.base
        return (
            self.base
            + self.top * math.exp(-(1.0 - v) / self.l_top)
            + self.edge * math.exp(-min(u, 1.0 - u) / self.l_edge)
        )


EXPOSURES = {"driving-rain": Exposure(), "uniform": Exposure(base=1.0, top=0.0, edge=0.0)}


def tile_seed(facade_seed: int, ix: int, iy: int) -> int:
    """The seed of tile (ix, iy): the first 8 bytes (little-endian) of
    ``BLAKE2b-64("deepweather-facade/v1:{facade_seed}:{ix}:{iy}")`` with the top bit cleared
    (a TOML integer). Stable across machines, Python versions and tile orders."""
    h = hashlib.blake2b(f"deepweather-facade/v1:{int(facade_seed)}:{int(ix)}:{int(iy)}".encode(), digest_size=8)
    return int.from_bytes(h.digest(), "little") & (2**63 - 1)


def tile_name(ix: int, iy: int) -> str:
    return f"T{ix:03d}_{iy:03d}"


# ----------------------------------------------------------------------------------------
# The plan


@dataclass(frozen=True)
class Tile:
    name: str
    ix: int
    iy: int
    offset: tuple[float, float]  # facade-local position of the tile's bottom-left corner, m
    seed: int
    exposure: float
    scene_toml: str  # the tile's fully resolved scene

    def public(self) -> dict:
        d = asdict(self)
        d.pop("scene_toml")
        return d


@dataclass(frozen=True)
class Plan:
    source: str
    size: tuple[float, float]
    tile: tuple[float, float]
    grid: tuple[int, int]
    seed: int
    steps: int
    exposure: str
    exposure_map: dict
    scene_toml: str
    tiles: tuple[Tile, ...]

    def public(self) -> dict:
        return {
            "deepweather": __version__,
            "scene": self.source,
            "size_m": list(self.size),
            "tile_m": list(self.tile),
            "grid": list(self.grid),
            "seed": self.seed,
            "steps": self.steps,
            "exposure": self.exposure,
            "exposure_map": self.exposure_map,
            "scene_sha256": hashlib.sha256(self.scene_toml.encode()).hexdigest(),
            "tiles": [t.public() for t in self.tiles],
        }


def parse_pair(text: str, option: str) -> tuple[float, float]:
    """``"3,2"`` → ``(3.0, 2.0)``; both finite and > 0."""
    parts = [p.strip() for p in str(text).replace("x", ",").split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        w, h = float(parts[0]), float(parts[1])
    except ValueError:
        raise SceneError(f"{option} {text}: expected W,H in metres, e.g. {option} 1.2,0.8", option) from None
    if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
        raise SceneError(f"{option} {text}: width and height must be finite and > 0 m", option)
    return w, h


def _whole(q: float) -> int | None:
    n = round(q)
    return n if n >= 1 and abs(q - n) <= 1e-6 * max(1.0, q) else None


def plan(
    scene: Scene,
    size: tuple[float, float],
    tile: tuple[float, float],
    steps: int | None = None,
    seed: int | None = None,
    exposure: str | Exposure = "driving-rain",
) -> Plan:
    """Tiles ``scene`` over a facade of ``size`` (W, H) in tiles of ``tile`` (w, h), validating
    every tile's scene; raises :class:`SceneError` naming the option at fault."""
    if isinstance(exposure, str):
        if exposure not in EXPOSURES:
            raise SceneError(f"--exposure {exposure}: expected one of {', '.join(EXPOSURES)}", "--exposure")
        emap, ename = EXPOSURES[exposure], exposure
    else:
        emap, ename = exposure, "custom"
    (W, H), (w, h) = size, tile
    for axis, total, part in (("width", W, w), ("height", H, h)):
        if part > total * (1 + 1e-9):
            raise SceneError(f"--tile {w:g},{h:g}: tile {axis} {part:g} m exceeds the facade {axis} {total:g} m (--size {W:g},{H:g})", "--tile")
        if _whole(total / part) is None:
            raise SceneError(
                f"--tile {w:g},{h:g}: the facade {axis} {total:g} m is not a whole number of tiles ({total / part:.3f}); "
                f"choose a tile {axis} that divides it", "--tile")
    nx, ny = _whole(W / w), _whole(H / h)
    if nx * ny > MAX_TILES:
        raise SceneError(f"--size {W:g},{H:g} / --tile {w:g},{h:g}: {nx * ny} tiles, at most {MAX_TILES}", "--tile")
    vox = scene.h
    for axis, part in (("width", w), ("height", h)):
        if _whole(part / vox) is None:
            near = max(1, round(part / vox)) * vox
            raise SceneError(
                f"--tile {w:g},{h:g}: tile {axis} {part:g} m is not a whole number of voxels of patch.h = {vox:g} m, "
                f"so tiles would not meet (e.g. {near:.6g} m is {max(1, round(part / vox))} voxels)", "--tile")

    base = tomllib.loads(scene.to_toml())
    patch = base.get("patch", {})
    thickness = float(patch.get("size", [0.3, 0.3, 0.1])[2])
    origin = [float(x) for x in patch.get("origin", [0, 0, 0])]
    normal = _unit([float(x) for x in patch.get("normal", [0, 0, 1])])
    up = _unit([float(x) for x in patch.get("up", [0, 1, 0])])
    right = _cross(up, normal)
    fixed = list(base.get("boundary", {}).get("fixed", []))
    fixed += [s for s in SEAMS if s not in fixed]
    phases = base.get("climate", {}).get("phases", [])
    steps = int(steps if steps is not None else scene.steps)
    seed = int(seed if seed is not None else scene.seed)

    tiles = []
    for iy in range(ny):
        for ix in range(nx):
            u, v = (ix + 0.5) / nx, (iy + 0.5) / ny
            e = float(emap(u, v))
            ox, oy = ix * w, iy * h
            s = tile_seed(seed, ix, iy)
            o = [origin[k] + ox * right[k] + oy * up[k] for k in range(3)]
            overrides = [
                ("patch.size", _toml_value([w, h, thickness])),
                ("patch.origin", _toml_value(o)),
                ("boundary.fixed", _toml_value(fixed)),
                ("simulation.seed", str(s)),
                ("simulation.steps", str(steps)),
            ]
            for k, ph in enumerate(phases):
                r = float(ph.get("rain_mm_h", 10.0))
                overrides.append((f"climate.phases.{k}.rain_mm_h", _toml_value(min(MAX_RAIN_MM_H, r * e))))
            name = tile_name(ix, iy)
            try:
                core = _core.Scene.from_toml_bytes(scene.to_toml().encode(), overrides)
            except SceneError as err:
                raise SceneError(f"{scene.source}: tile {name} of --tile {w:g},{h:g}: {err.args[0]}", err.args[1]) from None
            tiles.append(Tile(name, ix, iy, (ox, oy), s, e, core.to_toml()))
    return Plan(scene.source, (W, H), (w, h), (nx, ny), seed, steps, ename, asdict(emap), scene.to_toml(), tuple(tiles))


def _unit(v):
    n = math.sqrt(sum(x * x for x in v)) or 1.0
    return [x / n for x in v]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


# ----------------------------------------------------------------------------------------
# Tiles (run on the workers)


def tile_finished(tile_dir: Path, tile: Tile, steps: int) -> dict | None:
    """The tile's summary if ``tile_dir`` holds a finished run of exactly this tile."""
    try:
        summary = json.loads((tile_dir / "summary.json").read_text())
        text = (tile_dir / "scene.toml").read_text()
    except (OSError, ValueError):
        return None
    body = text.split("\n", 1)[1] if text.startswith("#") else text
    if summary.get("seed") != tile.seed or summary.get("steps") != steps or body != tile.scene_toml:
        return None
    return summary


def run_tile(out: str, tile: Tile, steps: int, threads: int = 1, source: str = "facade") -> dict:
    """Runs one tile into ``out/tiles/<name>`` (a Dask task; idempotent)."""
    import resource

    from deepweather.run import run as run_scene

    tiles = Path(out) / TILES
    final = tiles / tile.name
    done = tile_finished(final, tile, steps)
    if done is None:
        tmp = tiles / f".{tile.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.part"
        scene = Scene(_core.Scene.from_toml_bytes(tile.scene_toml.encode(), []), f"{source}#{tile.name}")
        run_scene(scene, tmp, progress=False, threads=threads)
        if final.exists():  # a duplicate run of this tile finished first, or a stale folder
            if tile_finished(final, tile, steps) is not None:
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                shutil.rmtree(final)
        if not final.exists():
            try:
                os.rename(tmp, final)
            except OSError:  # a duplicate finished in between
                if tile_finished(final, tile, steps) is None:
                    raise
                shutil.rmtree(tmp, ignore_errors=True)
        done = tile_finished(final, tile, steps)
        if done is None:
            raise OutputError(f"{final}: tile did not complete")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    return {
        "name": tile.name,
        "seed": tile.seed,
        "digest": done["digest"],
        "steps": done["steps"],
        "wall_s": done["wall_s"],
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "worker_peak_rss_mb": rss,
    }


# ----------------------------------------------------------------------------------------
# Stitching


def _placed(g, t: Tile, p: Plan):
    """The mesh ``g`` of tile ``t`` (tile-local) in facade coordinates, without the faces on the
    seams it shares with a neighbouring tile: those lie inside the facade (seam voxels are fixed,
    so the planes are exact)."""
    import numpy as np

    if len(g.faces) == 0:
        return g
    (nx, ny), (w, h) = p.grid, p.tile
    c, n = g.triangles_center, g.face_normals
    eps = 1e-6 + 1e-5 * max(w, h)
    drop = np.zeros(len(g.faces), bool)
    for axis, i, count, length in ((0, t.ix, nx, w), (1, t.iy, ny, h)):
        if i > 0:
            drop |= (np.abs(c[:, axis]) < eps) & (n[:, axis] < -0.5)
        if i < count - 1:
            drop |= (np.abs(c[:, axis] - length) < eps) & (n[:, axis] > 0.5)
    if drop.any():
        g.update_faces(~drop)
        g.remove_unreferenced_vertices()
    # Translate into place; vertices on the tile's sides take the exact seam coordinate k·w
    # (k·h), computed the same way by both neighbours, so they share them bit for bit (no
    # hairline gaps from float rounding).
    v = np.array(g.vertices, dtype=np.float64)
    for axis, i, length in ((0, t.ix, w), (1, t.iy, h)):
        lo, hi = np.abs(v[:, axis]) < eps, np.abs(v[:, axis] - length) < eps
        v[:, axis] += t.offset[axis]
        v[lo, axis] = i * length
        v[hi, axis] = (i + 1) * length
    g.vertices = v
    return g


def stitch(out: str | Path, p: Plan) -> list[str]:
    """Writes ``facade/NNNNNN.glb`` for every snapshot all tiles have; returns the paths."""
    import numpy as np
    import trimesh

    out = Path(out)
    (out / FACADE).mkdir(exist_ok=True)
    steps = None
    for t in p.tiles:
        have = {f.name for f in (out / TILES / t.name / "frames").glob("[0-9]*[0-9].glb")}
        steps = have if steps is None else steps & have
    written = []
    for fname in sorted(steps or ()):
        by_material: dict[str, list] = {}
        materials = {}
        for t in p.tiles:
            scene = trimesh.load(out / TILES / t.name / "frames" / fname, force="scene")
            for node in scene.graph.nodes_geometry:
                transform, gname = scene.graph[node]
                g = scene.geometry[gname].copy()
                g.apply_transform(transform)
                g = _placed(g, t, p)
                mat = getattr(g.visual, "material", None)
                key = getattr(mat, "name", None) or gname
                materials.setdefault(key, mat)
                by_material.setdefault(key, []).append(g)
        merged = trimesh.Scene()
        for key in sorted(by_material):
            parts = by_material[key]
            verts, faces, n = [], [], 0
            for g in parts:
                verts.append(np.asarray(g.vertices))
                faces.append(np.asarray(g.faces) + n)
                n += len(g.vertices)
            mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
            if materials[key] is not None:
                mesh.visual = trimesh.visual.TextureVisuals(material=materials[key])
            merged.add_geometry(mesh, geom_name=key, node_name=key)
        final = out / FACADE / fname
        tmp = final.with_name(f".{fname}.part")
        tmp.write_bytes(merged.export(file_type="glb"))
        os.replace(tmp, final)
        written.append(str(final.relative_to(out)))
    return written


# ----------------------------------------------------------------------------------------
# The facade run (client side)


class FacadeInterrupted(Interrupted):
    """A facade stopped by Ctrl-C; its finished tiles are kept for ``--resume``."""

    def __init__(self, done: int, total: int):
        Exception.__init__(self, f"interrupted with {done} of {total} tiles finished; run the same command with --resume to continue")
        self.done, self.total = done, total


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def _first_difference(a, b, path=""):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k == "deepweather":
                continue
            d = _first_difference(a.get(k), b.get(k), f"{path}.{k}" if path else k)
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    return None if a == b else f"{path}: was {json.dumps(a)[:60]}, now {json.dumps(b)[:60]}"


def run_facade(
    scene: Scene,
    out: str | Path,
    size: tuple[float, float],
    tile: tuple[float, float],
    steps: int | None = None,
    seed: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    workers: int | None = None,
    threads: int = 1,
    exposure: str | Exposure = "driving-rain",
    progress: bool = True,
    console: Console | None = None,
) -> dict:
    """Runs the facade into ``out`` on a Dask cluster; returns the summary (also ``out/summary.json``)."""
    console = console or Console(stderr=True)
    p = plan(scene, size, tile, steps=steps, seed=seed, exposure=exposure)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    nonempty = out.exists() and any(out.iterdir())
    if nonempty and resume:
        try:
            before = json.loads((out / PLAN).read_text())
        except (OSError, ValueError):
            raise OutputError(f"{out}: --resume needs a facade folder (no readable {PLAN})") from None
        diff = _first_difference(before, json.loads(json.dumps(p.public())))
        if diff:
            raise OutputError(f"{out}: --resume with a different facade ({diff}); use the original options or another --out")
    elif nonempty and not overwrite:
        raise OutputError(f"{out}: folder is not empty; pass --resume to continue its facade, or --overwrite to replace it")
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise OutputError("facade runs need dask.distributed: pip install 'deepweather[facade]'") from None

    def prepare():
        """Writes the plan (once the cluster is up); returns the tiles to run and the finished ones."""
        if nonempty and not resume:
            shutil.rmtree(out)
        (out / TILES).mkdir(parents=True, exist_ok=True)
        _write_json(out / PLAN, p.public())
        write_text = f"# Resolved facade scene of a deepweather {__version__} facade run (source: {p.source}).\n" + p.scene_toml
        (out / "scene.toml").write_text(write_text)
        todo, skipped = [], {}
        for t in p.tiles:
            s = tile_finished(out / TILES / t.name, t, p.steps) if resume else None
            if s is None:
                todo.append(t)
            else:
                skipped[t.name] = s
        if resume:
            console.print(f"resume: {len(skipped)} of {len(p.tiles)} tiles already finished, {len(todo)} to run", highlight=False)
        return todo, skipped

    t0 = time.perf_counter()
    cluster = None
    results: dict[str, dict] = {}
    errors: list[str] = []
    worker_rss: dict[str, float] = {}
    n_workers = 0
    tiles_wall = 0.0
    import logging

    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="15s")
            except (OSError, TimeoutError) as e:
                raise OutputError(f"--scheduler {scheduler}: cannot connect ({e})") from None
        else:
            n = workers or max(1, os.cpu_count() or 1)
            cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        with client:
            if scheduler and not client.scheduler_info().get("workers"):
                try:
                    client.wait_for_workers(1, timeout=60)
                except TimeoutError:
                    raise OutputError(f"--scheduler {scheduler}: no workers joined within 60 s") from None
            info = client.scheduler_info()
            n_workers = len(info.get("workers", {}))
            where = scheduler or f"LocalCluster, {n_workers} worker processes on 127.0.0.1"
            try:
                dashboard = client.dashboard_link if "dashboard" in info.get("services", {}) else None
            except Exception:  # noqa: BLE001 — the link is informational
                dashboard = None
            console.print(f"cluster: {where}; dashboard: {dashboard or 'none (the scheduler serves none; bokeh installed?)'}", highlight=False, markup=False, soft_wrap=True)
            todo, skipped = prepare()
            t_submit = time.perf_counter()
            futures = {}
            token = uuid.uuid4().hex[:8]
            for t in todo:
                f = client.submit(run_tile, str(out.resolve()), t, p.steps, threads, p.source,
                                  key=f"deepweather-tile-{t.name}-{token}", retries=2, pure=False)
                futures[f] = t
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            bar = Progress(TextColumn("[bold]tiles"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                           console=console, disable=not progress)
            with bar:
                task = bar.add_task("tiles", total=len(p.tiles), completed=len(skipped))
                try:
                    for f in as_completed(list(futures)):
                        t = futures[f]
                        try:
                            results[t.name] = f.result()
                        except Exception as e:  # noqa: BLE001 — reported below, one line each
                            errors.append(f"tile {t.name}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
                        bar.update(task, advance=1)
                except KeyboardInterrupt:
                    client.cancel(list(futures))
                    raise FacadeInterrupted(len(results) + len(skipped), len(p.tiles)) from None
            tiles_wall = time.perf_counter() - t_submit
            try:
                import psutil  # a dependency of distributed

                worker_rss = {k: v / 2**20 for k, v in client.run(lambda: psutil.Process().memory_info().rss).items()}
            except Exception:  # noqa: BLE001 — informational only
                worker_rss = {}
    finally:
        if cluster is not None:
            cluster.close()
    wall = time.perf_counter() - t0
    if errors:
        raise OutputError(f"{out}: {len(errors)} of {len(todo)} tiles failed; first: {errors[0]} (rerun with --resume)")
    for tmp in (out / TILES).glob(".*.part"):
        shutil.rmtree(tmp, ignore_errors=True)
    frames = stitch(out, p)
    tiles = []
    for t in p.tiles:
        r = results.get(t.name)
        if r is None:
            s = skipped[t.name]
            r = {"name": t.name, "seed": t.seed, "digest": s["digest"], "steps": s["steps"], "wall_s": s["wall_s"], "skipped": True}
        tiles.append({**t.public(), **r})
    summary = {
        "deepweather": __version__,
        "scene": p.source,
        "size_m": list(p.size),
        "tile_m": list(p.tile),
        "grid": list(p.grid),
        "seed": p.seed,
        "steps": p.steps,
        "tiles_run": len(results),
        "tiles_skipped": len(skipped),
        "workers": n_workers,
        "scheduler": scheduler or "LocalCluster",
        "wall_s": wall,
        "tiles_wall_s": tiles_wall,
        "tiles_per_min": len(results) / max(tiles_wall, 1e-9) * 60.0 if results else None,
        "worker_rss_mb": worker_rss,
        "worker_peak_rss_mb": max((r.get("worker_peak_rss_mb", 0.0) for r in results.values()), default=None),
        "frames": frames,
        "tiles": tiles,
    }
    _write_json(out / "summary.json", summary)
    return summary


# ----------------------------------------------------------------------------------------
# The command (registered in cli.py)


def command(
    scene: str,
    size: str,
    tile: str,
    out: Path,
    scheduler: str | None,
    resume: bool,
    steps: int | None,
    seed: int | None,
    set_: list[str] | None,
    workers: int | None,
    threads: int,
    exposure: str,
    quiet: bool,
    overwrite: bool,
) -> None:
    from deepweather.cli import err_console, load_scene, out_console

    if resume and overwrite:
        raise OutputError("--resume and --overwrite exclude each other")
    if scheduler and workers:
        raise OutputError("--workers applies to the embedded LocalCluster only, not with --scheduler")
    if scheduler and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://", "ws://", "wss://")):
        raise OutputError(f"--scheduler {scheduler}: expected an address like tcp://127.0.0.1:8786")
    s = load_scene(scene, set_)
    summary = run_facade(
        s, out, parse_pair(size, "--size"), parse_pair(tile, "--tile"), steps=steps, seed=seed, scheduler=scheduler,
        resume=resume, overwrite=overwrite, workers=workers, threads=threads, exposure=exposure,
        progress=not quiet, console=err_console,
    )
    nx, ny = summary["grid"]
    rate = f"{summary['tiles_per_min']:.1f} tiles/min" if summary["tiles_per_min"] else "nothing to run"
    out_console.print(
        f"{nx}×{ny} tiles ({summary['tiles_run']} run, {summary['tiles_skipped']} skipped) of {summary['steps']} steps "
        f"in {summary['wall_s']:.1f} s ({rate}, {summary['workers']} workers); {len(summary['frames'])} facade frames",
        highlight=False, soft_wrap=True,
    )
    out_console.print(f"results in {Path(out).resolve()}", highlight=False, markup=False)


def register(app, handles_errors, scene_arg, set_opt) -> None:
    """Adds ``deepweather facade`` to the typer ``app`` (called from cli.py)."""
    import typer

    @app.command("facade")
    @handles_errors
    def facade(
        scene: str = scene_arg,
        size: str = typer.Option(..., "--size", metavar="W,H", help="Facade width and height, m."),
        tile: str = typer.Option(..., "--tile", metavar="W,H", help="Tile width and height, m (dividing --size; each tile a patch)."),
        out: Path = typer.Option(..., "--out", "-o", help="Output folder."),
        scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="tcp://HOST:PORT", help="An existing Dask scheduler (default: an embedded LocalCluster on 127.0.0.1)."),
        resume: bool = typer.Option(False, "--resume", help="Continue a facade in --out: skip the tiles already finished."),
        steps: Optional[int] = typer.Option(None, "--steps", min=0, help="Steps per tile (default: the scene's simulation.steps)."),
        seed: Optional[int] = typer.Option(None, "--seed", min=0, help="Facade seed; tile seeds derive from it (default: the scene's)."),
        set_: Optional[List[str]] = set_opt,
        workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Worker processes of the embedded LocalCluster (default: cores)."),
        threads: int = typer.Option(1, "--threads", min=0, help="Threads per tile (0 = all cores); results do not depend on it."),
        exposure: str = typer.Option("driving-rain", "--exposure", help="Rain exposure map over the facade: driving-rain (more at the top and edges) or uniform."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace a non-empty output folder."),
    ):
        """Tile a facade into patches and run them on a Dask cluster (tiles/, stitched facade/ meshes)."""
        command(scene, size, tile, out, scheduler, resume, steps, seed, set_, workers, threads, exposure, quiet, overwrite)


__all__ = ["Exposure", "EXPOSURES", "Plan", "Tile", "plan", "run_facade", "run_tile", "stitch", "tile_seed", "tile_name", "parse_pair"]
