"""``deepweather bench``: a fixed scenario timed stage by stage (DESIGN §10, issue #8).

The scenario is a preset (default ``standard-wall``) whose iron starts saturated, so that rust
grows, the plaster cracks and pieces fall within the measured steps, while rain keeps the
water stage busy. Results are printed as a table or one JSON object.

Rates come from the core's work counters (``Simulation.counters``), each given per second of
its own stage's time (``*_per_s``: the kernel's rate) and per second of the whole step
(``*_per_s_of_step``: what it means for the run). ``stage_floor_ms`` is each stage's
memory-bandwidth floor: the bytes its active set touches per step (the byte model of
``STAGE_BYTES`` over the counters, docs/PERFORMANCE.md) over a measured bandwidth;
``stage_divider_floor_ms`` the springs stage's compute floor: the square roots and divisions
its counted work needs (``STAGE_DIVIDES``) at the measured throughput of the solver's vectors
(``divider``), spread over the threads.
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


def machine() -> dict:
    """What the numbers were measured on: the CPU's model name (``/proc/cpuinfo``, where there
    is one) and the vector build of the solver's sweep it runs (each build gives the same
    bits, but not the same speed: compare timings only between the same machine and build)."""
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "solver_isa": _core.solver_isa()}


def prepare(sim: Simulation, below_x: float | None = None) -> None:
    """Keeps the iron, its rust and the space inside pipes saturated, so rust keeps growing
    and the mechanics have work to do (called before each step, outside the timing); with
    ``below_x`` (m), only those voxels whose position lies below that x."""
    s = sim.saturation.copy()
    m = sim.materials
    wet = (m == MATERIALS.index("iron")) | (m == MATERIALS.index("rust")) | (m == MATERIALS.index("space"))
    if below_x is not None:
        wet &= sim.positions[:, 0] < below_x
    s[wet] = 1.0
    sim._core.set_saturation(s)


def wet_out_of_range(wet: float) -> str | None:
    """What is wrong with the wet fraction ``wet``, or None where it is in (0, 1]."""
    if 0.0 < wet <= 1.0:
        return None
    return "outside the allowed range (0, 1] (the fraction of the iron's length in x held wet)"


def wet_limit_x(sim: Simulation, wet: float) -> float | None:
    """The x (m) below which :func:`prepare` holds the iron wet for the fraction ``wet`` of
    the iron's extent in x (None: all of it). The scenario's knob for how much moves per
    step: the pipes of the presets run along x, so rust grows along ``wet`` of their length."""
    if (why := wet_out_of_range(wet)) is not None:
        raise ValueError(f"bench: wet = {wet} is {why}")
    if wet == 1.0:
        return None
    x = sim.positions[sim.materials == MATERIALS.index("iron"), 0]
    if x.size == 0:
        return None
    return float(x.min() + wet * (x.max() - x.min()))


def bandwidth(threads: int | None = None, mib: int = 256, repeats: int = 5) -> dict:
    """STREAM-like memory bandwidth of this machine (copy, scale, add, triad over f64 arrays
    of ``mib`` MiB each, best of ``repeats``), GB/s, with ``threads`` workers."""
    return dict(_core.bandwidth(threads=threads or 0, mib=mib, repeats=repeats))


def divider(iters: int = 2_000_000, repeats: int = 5) -> dict:
    """Best time per lane of a square root and a division of the solver's vectors on one core
    (the sweep's vector build, eight independent chains), ns: ``sqrt_ns_per_lane``,
    ``div_ns_per_lane``, and ``lanes`` per vector."""
    d = dict(_core.divider(iters=iters, repeats=repeats))
    d["lanes"] = int(d["lanes"])
    return d


# The square roots and divisions each stage's counted work needs, (counter, square roots,
# divisions) per count. Every spring the relaxation evaluates takes its length's square root
# and its force over that length; every voxel update then divides the force by Σk (three
# components) and takes the update's length (springs.rs, `Kernel::relax`). None can be left
# out without changing the bits, and a core has one unit for both.
STAGE_DIVIDES: dict[str, tuple[tuple[str, int, int], ...]] = {
    "springs": (("spring_updates", 1, 1), ("voxel_updates", 1, 3)),
}


def stage_divider_floors_ms(delta: dict, steps: int, div: dict, threads: int) -> dict:
    """Per-stage compute floor, ms per step: the square roots and divisions of ``STAGE_DIVIDES``
    over the counters ``delta`` of ``steps`` steps, at ``div``'s times per lane
    (:func:`divider`), on ``threads`` cores (one thread per core: SMT siblings would share
    a divider)."""
    out = {}
    for s, model in STAGE_DIVIDES.items():
        ns = sum(delta.get(c, 0) * (q * div["sqrt_ns_per_lane"] + d * div["div_ns_per_lane"]) for c, q, d in model)
        out[s] = ns / max(steps, 1) / max(threads, 1) / 1e6
    return out


# The byte model of docs/PERFORMANCE.md: bytes each stage moves per unit of counted work,
# (counter, bytes per count). Stages whose active sets are tiny in the scenario (reactions,
# expansion, connectivity, growth, falling) are not modelled: their floor is ~0.
STAGE_BYTES: dict[str, tuple[tuple[str, float], ...]] = {
    # A particle-step reads and writes its particle (pos, vel, water, cell, flags: ~40 B); a
    # free-flight substep looks up one cell's occupancy (4 B, ~8 B with the voxel's flags); a
    # hop reads the cell's occupancy, the voxel's material/flags/saturation and the six face
    # neighbours' occupancy and material (~40 B); a continuum cell update reads θ_r, e^{Bθ}
    # and the material of the cell (17 B; neighbours come from cache), writes the next θ_r
    # (8 B) and copies it back (16 B): 41 B.
    "water": (("particles_processed", 40.0), ("flight_substeps", 8.0), ("hops", 40.0), ("continuum_cell_updates", 41.0)),
    # The solver sweeps 8³-cell blocks through a copy of the block and a one-cell halo
    # (springs.rs): per cell swept it reads ≤ (10/8)³ = 1.95 cells of occupancy (4), key (4),
    # spring mask (4), position (12) and rest scale (4), 55 B, and per voxel update reads the
    # material (1) and writes the position (12): 68 B per voxel update. The 18 neighbours of
    # an update then come from the copy, in cache.
    "springs": (("voxel_updates", 68.0),),
    # Breakage checks the 18 springs of every voxel the solver moved, 30 B each.
    "breakage": (("touched_voxels", 18 * 30.0),),
    # Cracks hash every crack point (12 B position + 4 B crack + ~16 B of hash entry).
    "cracks": (("crack_points", 32.0),),
}


def stage_floors_ms(delta: dict, steps: int, bw_gb_s: float, full_pass_bytes: float) -> dict:
    """Per-stage memory-bandwidth floor, ms per step: modelled bytes touched per step over the
    bandwidth ``bw_gb_s``; ``full_pass`` is one pass over the whole state."""
    out = {}
    for s in STAGES:
        b = sum(delta.get(c, 0) * per for c, per in STAGE_BYTES.get(s, ())) / max(steps, 1)
        out[s] = b / (bw_gb_s * 1e9) * 1000.0
    out["full_pass"] = full_pass_bytes / (bw_gb_s * 1e9) * 1000.0
    return out


def bench(scene: Scene, steps: int = 200, threads: int | None = None, warmup: int = 5, wet: float = 1.0) -> dict:
    """Times ``steps`` steps of ``scene`` after ``warmup`` steps, its iron held wet along the
    fraction ``wet`` of its length (:func:`wet_limit_x`); see the module doc."""
    t0 = time.perf_counter()
    sim = Simulation(scene, threads=threads)
    generate_s = time.perf_counter() - t0
    below_x = wet_limit_x(sim, wet)
    for _ in range(warmup):
        prepare(sim, below_x)
        sim.step(1)
    counters0 = sim._core.counters()
    stage0 = sim.stage_seconds()
    step_ms = []
    per_stage = {s: [] for s in STAGES}
    for _ in range(steps):
        prepare(sim, below_x)
        t = time.perf_counter()
        sim.step(1)
        step_ms.append((time.perf_counter() - t) * 1000.0)
        row = sim.stats()
        for s in STAGES:
            per_stage[s].append(row[f"ms_{s}"])
    total_s = sum(step_ms) / 1000.0
    counters = sim._core.counters()
    delta = {k: counters[k] - counters0.get(k, 0) for k in counters}
    stats = sim.stats()
    stage_total = sim.stage_seconds()
    stage_s = {s: stage_total[s] - stage0[s] for s in STAGES}

    def rate(n: float, seconds: float) -> float | None:
        return n / seconds if seconds > 0 else None

    r = {
        "scene": scene.source,
        "threads": sim.threads,
        "voxels": sim.voxel_count,
        "springs": sim.spring_count,
        "steps": steps,
        "wet": wet,
        "steps_per_s": steps / total_s if total_s > 0 else None,
        "median_step_ms": float(np.median(step_ms)),
        "p99_step_ms": float(np.percentile(step_ms, 99)),
        "max_step_ms": float(np.max(step_ms)),
        "stage_ms": {s: float(np.mean(per_stage[s])) for s in STAGES},
        "stage_median_ms": {s: float(np.median(per_stage[s])) for s in STAGES},
        "stage_p99_ms": {s: float(np.percentile(per_stage[s], 99)) for s in STAGES},
        "stage_total_s": stage_s,
        # Per second of the stage's own time (the kernel's rate) …
        "particles_per_s": rate(delta["particles_processed"], stage_s["water"]),
        "spring_updates_per_s": rate(delta["spring_updates"], stage_s["springs"]),
        "voxel_updates_per_s": rate(delta["voxel_updates"], stage_s["springs"]),
        "continuum_cell_updates_per_s": rate(delta["continuum_cell_updates"], stage_s["water"]),
        # … and per second of the whole step.
        "particles_per_s_of_step": rate(delta["particles_processed"], total_s),
        "spring_updates_per_s_of_step": rate(delta["spring_updates"], total_s),
        "counters": delta,
        "generate_s": generate_s,
        "core_generate_s": sim.generate_s,
        "peak_rss_mb": peak_rss_mb(),
        "bytes_per_voxel": sim.bytes_per_voxel,
        "final": {k: stats[k] for k in ("springs_broken", "cracks", "fallen_voxels", "created_voxels") if k in stats},
        "digest": sim.digest(),
        "machine": machine(),
    }
    return r
