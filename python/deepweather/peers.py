"""``deepweather bench --peers``: our stages against what a user would otherwise reach for,
timed in the same run on the same data (issue #8, docs/PERFORMANCE.md).

- connected components of the standard wall's material grid: ``_core.connected_components``
  against ``cc3d.connected_components`` (connected-components-3d), 6- and 26-connectivity;
- marching cubes of a smoothed occupancy volume: ``_core.marching_cubes`` against
  ``skimage.measure.marching_cubes`` (Lewiner);
- one step of the continuum moisture transport (``simulation.transport = "diffusion"``,
  water.rs): our water stage against :func:`continuum_step_numpy`, a vectorised numpy
  implementation of the same explicit scheme.

Each ratio is peer time / our time (> 1: ours is faster), best of ``repeats`` for each side,
and each comparison first checks that both give the same answer.

The numpy scheme here is a reference implementation for the measurement and for the test that
pins it to the core (tests/test_bench.py); the simulation never runs it.
"""

from __future__ import annotations

import time

import numpy as np

from deepweather import _core
from deepweather.scene import Scene, _overrides
from deepweather.simulation import Simulation

NO_WATER = 255
WET_THRESHOLD = 1e-4  # water.rs WET_THRESHOLD
FILM_WETTING = 0.5  # water.rs FILM_WETTING


def _best(fn, repeats: int):
    best, out = float("inf"), None
    for _ in range(max(repeats, 1)):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


# --- boxes of cells, (lo, hi) with lo/hi as (x, y, kz), as CellBox in water.rs ---------------

def _union(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return (tuple(min(p, q) for p, q in zip(a[0], b[0])), tuple(max(p, q) for p, q in zip(a[1], b[1])))


def _grow(b, n, dims):
    if b is None:
        return None
    return (tuple(max(x - n, 0) for x in b[0]), tuple(min(x + n, d) for x, d in zip(b[1], dims)))


def _sl(b):
    """numpy slices [kz, y, x] of a box."""
    (x0, y0, z0), (x1, y1, z1) = b
    return (slice(z0, z1), slice(y0, y1), slice(x0, x1))


def _contains(outer, inner):
    return outer is not None and all(outer[0][k] <= inner[0][k] and outer[1][k] >= inner[1][k] for k in range(3))


def continuum_step_numpy(inp: dict) -> dict:
    """One step of the continuum transport of water.rs (``run_diffusion``), vectorised with
    numpy over the same active box: paper Eq. 4 with D = D₀·e^{B·θ_r}, explicit finite volumes
    with the Kirchhoff potential within a material, harmonic means of Δθ·D across materials,
    films (iron) wetted by their porous neighbours, a rain flux boundary that ponds once the
    surface saturates, substeps dt_s = h²/(14·D_max). ``inp`` is
    ``Simulation._core.continuum_inputs()``. Returns the new ``theta_r`` (flat, cell order)
    and the rain offered and accepted, litres."""
    nx, ny, nk = inp["dims"]
    dims = (nx, ny, nk)
    h, dt = inp["h"], inp["dt"]
    shape = (nk, ny, nx)
    cur = np.array(inp["theta_r"], np.float64).reshape(shape)
    cmat = np.asarray(inp["cell_mat"]).reshape(shape)
    ths, dth = np.asarray(inp["theta_s"]), np.asarray(inp["delta_theta"])
    d0, bb = np.asarray(inp["d0_m2_s"]), np.asarray(inp["b"])
    film_m = np.asarray(inp["film"], bool)
    dsat_m = d0 * np.exp(bb)  # D at saturation, per material
    landing = np.asarray(inp["landing"]).reshape(ny, nx)
    weight = np.asarray(inp["weight"], np.float64).reshape(ny, nx)
    q, raining = inp["q_m_s"], inp["raining"]
    face_l = h * h * 1000.0
    # Per-cell rain flag (landing cells when it rains) and the rain box.
    rained = np.zeros(shape, bool)
    rain_box = None
    if raining:
        iy, ix = np.nonzero(landing != np.iinfo(np.uint32).max)
        kz = landing[iy, ix].astype(np.int64)
        rained[kz, iy, ix] = True
        if len(ix):
            rain_box = ((int(ix.min()), int(iy.min()), int(kz.min())), (int(ix.max()) + 1, int(iy.max()) + 1, int(kz.max()) + 1))
    wet = None if inp["wet"] is None else (tuple(inp["wet"][0]), tuple(inp["wet"][1]))
    region = _union(_grow(wet, 1, dims), rain_box)
    out = {"theta_r": cur.ravel(), "offered_l": 0.0, "accepted_l": 0.0, "substeps": 0}
    if region is None:
        return out
    valid = cmat != NO_WATER
    m_all = np.where(valid, cmat, 0).astype(np.intp)
    film_all = valid & film_m[m_all]

    def dmax_of(mask):
        sel = mask & valid & ~film_all
        return float(dsat_m[m_all[sel]].max()) if sel.any() else 0.0

    # Loading (water.rs `load`): the stability bound from the wet or rained cells of each
    # newly loaded box.
    loaded = None
    d_max = 0.0

    def load(b, loaded, d_max):
        b = _grow(b, 1, dims)
        if _contains(loaded, b):
            return loaded, d_max
        allb = _union(loaded, b)
        s = _sl(allb)
        new = np.ones(cur[s].shape, bool)
        if loaded is not None:
            (lx0, ly0, lz0), (lx1, ly1, lz1) = loaded
            (ax0, ay0, az0), _ = allb
            new[lz0 - az0:lz1 - az0, ly0 - ay0:ly1 - ay0, lx0 - ax0:lx1 - ax0] = False
        cond = new & ((cur[s] >= WET_THRESHOLD) | rained[s]) & valid[s] & ~film_all[s]
        if cond.any():
            d_max = max(d_max, float(dsat_m[m_all[s][cond]].max()))
        return allb, d_max

    loaded, d_max = load(region, loaded, d_max)
    landing_d_max = dmax_of(rained) if raining else 0.0
    offered_total = accepted_total = 0.0
    t = 0.0
    while t < dt * (1.0 - 1e-12):
        dts = min(h * h / (14.0 * d_max), dt - t) if d_max > 0.0 else dt - t
        t += dts
        g = _grow(region, 1, dims)
        sg = _sl(g)
        # Sub-arrays over the region grown by one, padded by one cell of "no water".
        pad = lambda a, fill: np.pad(a[sg], 1, constant_values=fill)  # noqa: E731
        C, M, F = pad(cur, 0.0), pad(cmat, NO_WATER), pad(film_all, False)
        V = M != NO_WATER
        MI = np.where(V, M, 0).astype(np.intp)
        EX = np.where(V, np.exp(bb[MI] * C), 1.0)
        (rx0, ry0, rz0), (rx1, ry1, rz1) = region
        (gx0, gy0, gz0), _ = g
        ox, oy, oz = rx0 - gx0 + 1, ry0 - gy0 + 1, rz0 - gz0 + 1
        ex_, ey_, ez_ = rx1 - rx0, ry1 - ry0, rz1 - rz0

        def at(a, dx=0, dy=0, dz=0):
            return a[oz + dz:oz + dz + ez_, oy + dy:oy + dy + ey_, ox + dx:ox + dx + ex_]

        ri, vi, fi, mi, exi = at(C), at(V), at(F), at(MI), at(EX)
        d0i, bi, dthi, dsi = d0[mi], bb[mi], dth[mi], dsat_m[mi]
        di = d0i * exi
        small_b = np.abs(bi) < 1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            phii = np.where(small_b, d0i * ri, d0i * (exi - 1.0) / np.where(small_b, 1.0, bi))
            flux = np.zeros_like(ri)
            for dx, dy, dz in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
                rj, vj, fj, mj, exj = at(C, dx, dy, dz), at(V, dx, dy, dz), at(F, dx, dy, dz), at(MI, dx, dy, dz), at(EX, dx, dy, dz)
                d0j, dthj = d0[mj], dth[mj]
                dj = d0j * exj

                def harm(a, b):
                    return np.where(a + b > 0.0, 2.0 * a * b / np.where(a + b > 0.0, a + b, 1.0), 0.0)

                term_cf = harm(dthj * dj, dthi * d0j * np.exp(bb[mj])) * np.maximum(np.minimum(rj / FILM_WETTING, 1.0) - ri, 0.0) / h
                term_nf = -harm(dthi * di, dthj * d0i * np.exp(bi)) * np.maximum(np.minimum(ri / FILM_WETTING, 1.0) - rj, 0.0) / h
                phij = np.where(small_b, d0i * rj, d0i * (exj - 1.0) / np.where(small_b, 1.0, bi))
                term_same = dthi * (phij - phii) / h
                term_diff = harm(dthi * di, dthj * dj) * (rj - ri) / h
                term = np.where(
                    fi & fj, 0.0,
                    np.where(fi, term_cf,
                             np.where(fj, term_nf,
                                      np.where((ri < WET_THRESHOLD) & (rj < WET_THRESHOLD), 0.0,
                                               np.where(mi == mj, term_same, term_diff)))))
                flux = flux + np.where(vi & vj, term, 0.0)
            # Rain: the flux boundary, ponded once the surface saturates.
            rain_here = at(np.pad(rained[sg], 1, constant_values=False)) & vi
            if raining and rain_here.any():
                w = np.broadcast_to(weight[ry0:ry1, rx0:rx1][None], ri.shape)
                offered = q * w
                phi1 = np.where(small_b, d0i, d0i * (np.exp(bi) - 1.0) / np.where(small_b, 1.0, bi))
                pond = np.where(fi, np.maximum(1.0 - ri, 0.0) * dthi * h / dts, np.maximum(dthi * (phi1 - phii) / (0.5 * h), 0.0))
                inflow = np.where(rain_here, np.minimum(offered, pond), 0.0)
                flux = flux + inflow
                accepted_total += float(inflow.sum()) * dts * face_l
                offered_total += float(np.where(rain_here, offered, 0.0).sum()) * dts * face_l
            rn = np.where(vi, ri + dts * flux / (h * dthi), ri)
        wet_cells = vi & (rn >= WET_THRESHOLD)
        new_wet = None
        if wet_cells.any():
            kz_, iy_, ix_ = np.nonzero(wet_cells)
            new_wet = ((rx0 + int(ix_.min()), ry0 + int(iy_.min()), rz0 + int(kz_.min())),
                       (rx0 + int(ix_.max()) + 1, ry0 + int(iy_.max()) + 1, rz0 + int(kz_.max()) + 1))
        dm = float(dsi[wet_cells & ~fi].max()) if (wet_cells & ~fi).any() else 0.0
        d_max = max(landing_d_max, dm)
        cur[_sl(region)] = rn
        out["substeps"] += 1
        wet = new_wet
        nr = _union(_grow(wet, 1, dims), rain_box)
        if nr is not None:
            region = nr
            loaded, d_max = load(region, loaded, d_max)
    out.update(theta_r=cur.ravel(), offered_l=offered_total, accepted_l=accepted_total)
    return out


def theta_r_of(sim: Simulation, inp: dict) -> np.ndarray:
    """θ_r per cell from ``sim``'s voxel saturation (cells without water: ``inp``'s value)."""
    nx, ny, nk = inp["dims"]
    r = np.array(inp["theta_r"], np.float64)
    cm = np.asarray(inp["cell_mat"])
    cells = sim.cells.astype(np.int64)
    idx = cells[:, 0] + nx * (cells[:, 1] + ny * cells[:, 2])
    keep = (~sim.fallen) & (cm[idx] != NO_WATER)
    m = cm[idx[keep]].astype(np.intp)
    s = sim.saturation[keep].astype(np.float64)
    r[idx[keep]] = (s * np.asarray(inp["theta_s"])[m] - np.asarray(inp["theta_i"])[m]) / np.asarray(inp["delta_theta"])[m]
    return r


def material_grid(sim: Simulation) -> np.ndarray:
    """Material code + 1 per lattice cell (0 = empty), numpy shape (nk, ny, nx), uint8."""
    nx, ny, nz, margin = sim.lattice_dims
    g = np.zeros((nz + margin, ny, nx), np.uint8)
    c = sim.cells
    keep = ~sim.fallen
    g[c[keep, 2], c[keep, 1], c[keep, 0]] = sim.materials[keep] + 1
    return g


def peer_components(grid: np.ndarray, repeats: int = 5) -> list[dict]:
    import cc3d

    # A labelling takes ~2 ms, the order of this machine's scheduling noise: best of at least
    # 20 for each side.
    repeats = max(repeats, 20)
    rows = []
    for conn in (6, 26):
        t_ours, (ours, n_ours) = _best(lambda: _core.connected_components(grid, conn), repeats)
        t_peer, (theirs, n_peer) = _best(lambda: cc3d.connected_components(grid, connectivity=conn, return_N=True), repeats)
        pairs = np.unique(np.stack([ours.ravel(), theirs.ravel().astype(np.uint32)]), axis=1).shape[1]
        rows.append({
            "stage": f"connected components ({conn}-connected)", "peer": "cc3d.connected_components",
            "ours_ms": t_ours * 1e3, "peer_ms": t_peer * 1e3, "ratio": t_peer / t_ours,
            "agree": bool(n_ours == n_peer and pairs == n_ours + 1), "detail": f"{n_ours} components, {grid.size:,} cells",
        })
    return rows


def peer_marching_cubes(grid: np.ndarray, repeats: int = 5) -> dict:
    from scipy import ndimage
    from skimage import measure

    vol = np.pad((grid == 1).astype(np.float32), 1)  # lime plaster (code 0 + 1), closed
    vol = ndimage.uniform_filter(vol, 3).astype(np.float32)
    t_ours, (v1, f1) = _best(lambda: _core.marching_cubes(vol, 0.5), repeats)
    t_peer, (v2, f2, _, _) = _best(lambda: measure.marching_cubes(vol, 0.5, method="lewiner"), repeats)

    def area(v, f):
        tri = v[f].astype(np.float64)
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()

    a1, a2 = area(v1, f1), area(v2, f2)
    return {
        "stage": "marching cubes", "peer": "skimage.measure.marching_cubes (lewiner)",
        "ours_ms": t_ours * 1e3, "peer_ms": t_peer * 1e3, "ratio": t_peer / t_ours,
        "agree": bool(len(v1) == len(v2) and abs(a1 / a2 - 1) < 1e-3),
        "detail": f"{vol.size:,} cells, {len(v1):,} vertices / {len(v2):,}, {len(f1):,} faces / {len(f2):,}",
    }


def peer_continuum(scene: Scene, threads: int | None, wet_steps: int = 30, repeats: int = 3) -> dict:
    """Our water stage in diffusion mode against the numpy scheme, on ``scene`` after
    ``wet_steps`` steps of rain (a wet front in the plaster)."""
    sc = Scene(_core.Scene.from_toml_bytes(scene.to_toml().encode(), _overrides([("simulation.transport", "diffusion")])), scene.source)
    sim = Simulation(sc, threads=threads)
    sim.step(wet_steps)
    inp = sim._core.continuum_inputs()
    t_peer, res = _best(lambda: continuum_step_numpy(inp), repeats)
    # Ours: the water stage alone on the same field (compared), then again on the field it
    # left (as many times as the peer ran, for the best time: the field barely changes).
    before = sim.stats()
    t_ours = sim._core.run_stage("water")
    after = sim.stats()
    r_ours = theta_r_of(sim, inp)
    for _ in range(max(repeats, 1) - 1):
        t_ours = min(t_ours, sim._core.run_stage("water"))
    err = float(np.max(np.abs(r_ours - res["theta_r"])))
    runoff = after["runoff_l"] - before["runoff_l"]
    return {
        "stage": "continuum moisture step", "peer": "numpy (same explicit scheme)",
        "ours_ms": t_ours * 1e3, "peer_ms": t_peer * 1e3, "ratio": t_peer / t_ours,
        "agree": bool(err < 1e-5 and abs(runoff - (res["offered_l"] - res["accepted_l"])) <= 1e-9 * max(res["offered_l"], 1e-30)),
        "detail": f"{res['substeps']} substeps, max |Δθ_r| = {err:.1e}",
    }


def peers(scene: Scene, threads: int | None = None, repeats: int = 5) -> list[dict]:
    """The peer table for ``scene`` (see the module doc)."""
    sim = Simulation(scene, threads=threads)
    grid = material_grid(sim)
    rows = peer_components(grid, repeats)
    rows.append(peer_marching_cubes(grid, repeats))
    rows.append(peer_continuum(scene, threads, repeats=max(1, repeats // 2)))
    return rows
