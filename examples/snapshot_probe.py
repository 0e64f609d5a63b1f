"""The cost of one snapshot of a run and of each of its outputs (docs/PERFORMANCE.md).

    python examples/snapshot_probe.py RUN_DIR [REPEATS]

Loads the checkpoint of the run in RUN_DIR (e.g. ``deepweather run standard-wall --steps 1600
--out /tmp/r1600``), writes one snapshot into a scratch folder (imports and first-touch costs),
then prints the fastest of REPEATS (default 5) calls of the snapshot and of each writer.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from deepweather import fields, meshes
from deepweather.run import write_snapshot
from deepweather.scene import Scene
from deepweather.simulation import Simulation


def fastest(f, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def main(run_dir: Path, repeats: int) -> None:
    sim = Simulation.from_checkpoint(Scene.from_toml(run_dir / "scene.toml"), run_dir / "checkpoint.ckpt")
    out = Path(tempfile.mkdtemp(prefix="snapshot_probe_"))
    (out / "frames").mkdir()
    t = time.perf_counter()
    write_snapshot(sim, out)
    print(f"step {sim.step_index}, {sim.threads} threads; first snapshot {1000 * (time.perf_counter() - t):.1f} ms")
    grid = meshes.voxel_grid(sim)
    parts = {
        "snapshot": lambda: write_snapshot(sim, out),
        "voxel GLB": lambda: sim.export_glb(out / "voxels.glb"),
        "cracks PLY": lambda: sim._core.export_cracks_ply(str(out / "cracks.ply")),
        "voxel grid": lambda: meshes.voxel_grid(sim),
        "smoothed GLB": lambda: meshes.export_smooth_glb(sim, out / "smooth.glb", grid=grid),
        "fallen GLB": lambda: meshes.export_fallen_glb(sim, out / "fallen.glb"),
        "VTI fields": lambda: fields.write_vti(sim, out / "fields.vti", grid),
    }
    for name, f in parts.items():
        print(f"{name:14s} {1000 * fastest(f, repeats):8.1f} ms")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 5)
