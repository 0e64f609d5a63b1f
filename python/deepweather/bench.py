"""``deepweather bench``: a fixed scenario timed stage by stage (DESIGN §10, issue #8).

The scenario is a preset (default ``standard-wall``) whose iron starts saturated, so that rust
grows, the plaster cracks and pieces fall within the measured steps, while rain keeps the
water stage busy. Results are printed as a table or one JSON object.
"""

from __future__ import annotations

import resource
import time

import numpy as np

from deepweather import _core
from deepweather.scene import Scene
from deepweather.simulation import MATERIALS, STAGES, Simulation


def peak_rss_mb() -> float:
    """Peak resident memory of this process, MB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def prepare(sim: Simulation) -> None:
    """Keeps the iron, its rust and the space inside pipes saturated, so rust keeps growing
    and the mechanics have work to do (called before each step, outside the timing)."""
    s = sim.saturation.copy()
    m = sim.materials
    wet = (m == MATERIALS.index("iron")) | (m == MATERIALS.index("rust")) | (m == MATERIALS.index("space"))
    s[wet] = 1.0
    sim._core.set_saturation(s)


def bench(scene: Scene, steps: int = 200, threads: int | None = None, warmup: int = 5) -> dict:
    t0 = time.perf_counter()
    sim = Simulation(scene, threads=threads)
    generate_s = time.perf_counter() - t0
    for _ in range(warmup):
        prepare(sim)
        sim.step(1)
    counters0 = sim._core.counters() if hasattr(sim._core, "counters") else {}
    stage0 = sim.stage_seconds()
    step_ms = []
    per_stage = {s: [] for s in STAGES}
    for _ in range(steps):
        prepare(sim)
        t = time.perf_counter()
        sim.step(1)
        step_ms.append((time.perf_counter() - t) * 1000.0)
        row = sim.stats()
        for s in STAGES:
            per_stage[s].append(row[f"ms_{s}"])
    total_s = sum(step_ms) / 1000.0
    counters = sim._core.counters() if hasattr(sim._core, "counters") else {}
    delta = {k: counters[k] - counters0.get(k, 0) for k in counters}
    stats = sim.stats()
    stage_total = sim.stage_seconds()
    return {
        "scene": scene.source,
        "threads": sim.threads,
        "voxels": sim.voxel_count,
        "springs": sim.spring_count,
        "steps": steps,
        "steps_per_s": steps / total_s if total_s > 0 else None,
        "median_step_ms": float(np.median(step_ms)),
        "p99_step_ms": float(np.percentile(step_ms, 99)),
        "max_step_ms": float(np.max(step_ms)),
        "stage_ms": {s: float(np.mean(per_stage[s])) for s in STAGES},
        "stage_median_ms": {s: float(np.median(per_stage[s])) for s in STAGES},
        "stage_total_s": {s: stage_total[s] - stage0[s] for s in STAGES},
        "particles_per_s": delta.get("particles_processed", 0) / total_s if "particles_processed" in delta else None,
        "spring_updates_per_s": delta.get("spring_updates", 0) / total_s if "spring_updates" in delta else None,
        "counters": delta,
        "generate_s": generate_s,
        "peak_rss_mb": peak_rss_mb(),
        "bytes_per_voxel": sim.bytes_per_voxel,
        "final": {k: stats[k] for k in ("springs_broken", "cracks", "fallen_voxels", "created_voxels") if k in stats},
        "digest": sim.digest(),
    }
