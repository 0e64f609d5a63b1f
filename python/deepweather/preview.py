"""Quick-look pictures of GLB frames without Blender: an orthographic z-buffer rasteriser in
numpy with Lambert shading and a low sun. For production renders use ``deepweather render``
(Blender Cycles)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    return rx @ ry


def load_triangles(glb: str | Path, hide=()):
    """Triangles (T, 3, 3), normals (T, 3) and linear RGB colours (T, 3) of a GLB file,
    without the materials named in ``hide``."""
    import trimesh

    scene = trimesh.load(glb, force="scene")
    tris, normals, colours = [], [], []
    for name, geom in scene.geometry.items():
        transform = scene.graph.get(name)[0] if name in scene.graph.nodes else np.eye(4)
        g = geom.copy()
        g.apply_transform(transform)
        mat = getattr(g.visual, "material", None)
        if getattr(mat, "name", None) in set(hide) or name in set(hide):
            continue
        c = np.array(getattr(mat, "baseColorFactor", None) if mat is not None and getattr(mat, "baseColorFactor", None) is not None else [180, 180, 180, 255], float)[:3]
        c = c / 255.0 if c.max() > 1.0 else c
        tris.append(g.triangles)
        normals.append(g.face_normals)
        colours.append(np.repeat(c[None, :], len(g.faces), axis=0))
    if not tris:
        return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(tris), np.concatenate(normals), np.concatenate(colours)


def render(triangles, normals, colours, size=(1024, 1024), yaw=-28.0, pitch=22.0, sun=(-0.6, 0.5, 0.6), background=(0.93, 0.94, 0.96)):
    """RGB image (H, W, 3) float in [0, 1] of the triangles seen orthographically."""
    w, h = size
    img = np.empty((h, w, 3))
    img[:] = background
    if len(triangles) == 0:
        return img
    r = _rotation(yaw, pitch)
    v = triangles.reshape(-1, 3) @ r.T
    n = normals @ r.T
    sun = np.asarray(sun, float) @ r.T
    sun /= np.linalg.norm(sun)
    lo, hi = v.min(0), v.max(0)
    scale = 0.92 * min(w / max(hi[0] - lo[0], 1e-9), h / max(hi[1] - lo[1], 1e-9))
    cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
    px = (v[:, 0] - cx) * scale + w / 2
    py = h / 2 - (v[:, 1] - cy) * scale
    pz = v[:, 2]
    P = np.stack([px, py, pz], 1).reshape(-1, 3, 3)
    # Back-face culling (camera looks down −z in view space).
    keep = n[:, 2] > 1e-6
    P, n, colours = P[keep], n[keep], colours[keep]
    shade = 0.35 + 0.65 * np.clip(n @ sun, 0.0, 1.0)
    col = np.clip(colours * shade[:, None], 0, 1) ** (1 / 2.2)
    depth = np.full(h * w, -np.inf)
    out = img.reshape(-1, 3)
    x0 = np.floor(P[:, :, 0].min(1)).astype(int)
    y0 = np.floor(P[:, :, 1].min(1)).astype(int)
    span = int(np.ceil(max((P[:, :, 0].max(1) - x0).max(), (P[:, :, 1].max(1) - y0).max()))) + 1
    ox, oy = np.meshgrid(np.arange(span), np.arange(span))
    ox, oy = ox.ravel(), oy.ravel()
    chunk = max(1, 4_000_000 // (span * span))
    for s in range(0, len(P), chunk):
        T = P[s:s + chunk]
        sx = x0[s:s + chunk, None] + ox[None, :] + 0.5
        sy = y0[s:s + chunk, None] + oy[None, :] + 0.5
        a, b, c = T[:, 0, None, :], T[:, 1, None, :], T[:, 2, None, :]
        d = (b[..., 1] - c[..., 1]) * (a[..., 0] - c[..., 0]) + (c[..., 0] - b[..., 0]) * (a[..., 1] - c[..., 1])
        d = np.where(np.abs(d) < 1e-12, 1e-12, d)
        l1 = ((b[..., 1] - c[..., 1]) * (sx - c[..., 0]) + (c[..., 0] - b[..., 0]) * (sy - c[..., 1])) / d
        l2 = ((c[..., 1] - a[..., 1]) * (sx - c[..., 0]) + (a[..., 0] - c[..., 0]) * (sy - c[..., 1])) / d
        l3 = 1 - l1 - l2
        inside = (l1 >= -1e-6) & (l2 >= -1e-6) & (l3 >= -1e-6) & (sx >= 0) & (sx < w) & (sy >= 0) & (sy < h)
        z = l1 * a[..., 2] + l2 * b[..., 2] + l3 * c[..., 2]
        ti, si = np.nonzero(inside)
        idx = (sy[ti, si].astype(int)) * w + sx[ti, si].astype(int)
        zz = z[ti, si]
        order = np.lexsort((-zz, idx))
        idx, zz, ti = idx[order], zz[order], ti[order]
        first = np.ones(len(idx), bool)
        first[1:] = idx[1:] != idx[:-1]
        idx, zz, ti = idx[first], zz[first], ti[first]
        closer = zz > depth[idx]
        depth[idx[closer]] = zz[closer]
        out[idx[closer]] = col[s + ti[closer]]
    return img


def render_glb(glb: str | Path, png: str | Path, size=(1024, 1024), hide=(), **view) -> Path:
    """Renders ``glb`` to ``png`` (orthographic quick look), leaving out materials in ``hide``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img = render(*load_triangles(glb, hide), size=size, **view)
    png = Path(png)
    plt.imsave(png, np.clip(img, 0, 1))
    return png
