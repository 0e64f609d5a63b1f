"""A demonstration of rigid bricks and animated falls, and frames of it
(``python -m deepweather.falls_demo``) — what docs/images/falls-standard-wall*.png show.

``python -m deepweather.falls_demo make OUT STEPS [KEY=VALUE …]`` runs ``standard-wall`` with
rigid bricks and animated falls, the iron of its pipe kept wet (as rain does once it reaches the
pipe; the benchmark does the same), snapshots every ``STEPS/4`` steps, and writes the run
folder with ``animation.glb``/``animation.usdc``. ``python -m deepweather.falls_demo frames OUT
PREFIX T1 T2 …`` renders the wall and its pieces posed at animation times T1, T2, … (quick-look
rasteriser of ``preview.py``) to ``PREFIX-<t>.png`` and a strip ``PREFIX.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np



def _load(path: Path):
    import json
    import struct

    data = path.read_bytes()
    jlen, _ = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20 : 20 + jlen])
    blen, _ = struct.unpack_from("<II", data, 20 + jlen)
    blob = data[28 + jlen : 28 + jlen + blen]
    sizes = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}
    dts = {5126: np.float32, 5125: np.uint32}

    def acc(i):
        a = doc["accessors"][i]
        v = doc["bufferViews"][a["bufferView"]]
        n = a["count"] * sizes[a["type"]]
        arr = np.frombuffer(blob, dts[a["componentType"]], n, v.get("byteOffset", 0) + a.get("byteOffset", 0))
        return arr.reshape(a["count"], -1) if sizes[a["type"]] > 1 else arr

    return doc, acc


def _sample(times, values, t, step):
    i = np.searchsorted(times, t, side="right") - 1
    if i < 0:
        return values[0]
    if step or i + 1 >= len(times):
        return values[i]
    f = (t - times[i]) / max(times[i + 1] - times[i], 1e-12)
    v = values[i] * (1 - f) + values[i + 1] * f
    if len(v) == 4:
        v = v / np.linalg.norm(v)
    return v


def _quat(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def triangles_at(glb: Path, t: float):
    """Triangles, normals and colours of ``glb``'s scene at animation time ``t``."""
    doc, acc = _load(glb)
    anim = doc["animations"][0]
    trs = {}
    for ch in anim["channels"]:
        s = anim["samplers"][ch["sampler"]]
        trs.setdefault(ch["target"]["node"], {})[ch["target"]["path"]] = (acc(s["input"]), acc(s["output"]), s["interpolation"] == "STEP")
    tris, nrms, cols = [], [], []
    for ni, node in enumerate(doc["nodes"]):
        if "mesh" not in node:
            continue
        ch = trs.get(ni, {})
        scale = _sample(ch["scale"][0], ch["scale"][1], t, True)[0] if "scale" in ch else 1.0
        if scale == 0:
            continue
        tr = _sample(*ch["translation"][:2], t, False) if "translation" in ch else np.array(node.get("translation", [0, 0, 0]))
        rot = _quat(_sample(*ch["rotation"][:2], t, False)) if "rotation" in ch else np.eye(3)
        for prim in doc["meshes"][node["mesh"]]["primitives"]:
            pos = acc(prim["attributes"]["POSITION"]) @ rot.T + tr
            idx = acc(prim["indices"]).reshape(-1, 3)
            tri = pos[idx]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            c = doc["materials"][prim["material"]]["pbrMetallicRoughness"]["baseColorFactor"][:3]
            tris.append(tri)
            nrms.append(n)
            cols.append(np.repeat(np.array(c)[None], len(tri), 0))
    return np.concatenate(tris), np.concatenate(nrms), np.concatenate(cols)


def make(out: Path, steps: int, sets: list[str]) -> dict:
    """The demonstration run (module doc)."""
    import json
    import shutil

    from deepweather import run as runmod
    from deepweather.scene import Scene
    from deepweather.simulation import MATERIALS, Simulation

    overrides = [tuple(kv.split("=", 1)) for kv in ["simulation.rigid_bricks=true", "simulation.animate_falls=true",
                 f"simulation.steps={steps}", f"simulation.snapshot_every={max(1, steps // 4)}", *sets]]
    scene = Scene.from_preset("standard-wall", overrides)
    sim = Simulation(scene)
    shutil.rmtree(out, ignore_errors=True)
    (out / "frames").mkdir(parents=True)
    (out / "scene.toml").write_text(scene.to_toml())
    opts = runmod.SnapshotOutputs(smooth=False, fields=False)
    frames = runmod.write_snapshot(sim, out, opts)
    every = max(1, steps // 4)
    for k in range(steps):
        s = np.array(sim.saturation)
        s[np.isin(sim.materials, [MATERIALS.index("iron"), MATERIALS.index("rust")])] = 1.0
        sim._core.set_saturation(s.astype(np.float32))
        sim.step()
        if (k + 1) % every == 0 or k + 1 == steps:
            frames += runmod.write_snapshot(sim, out, opts)
    animation = runmod._write_animation(sim, scene, out, frames, opts)
    summary = {"steps": sim.step_index, "stats": sim.stats(), "animation": animation, "rigid_s": sim._core.rigid_stage_seconds()[1],
               "fall_dynamics_s": sim._core.fall_dynamics_s, "stage_s": sim.stage_seconds()}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str]) -> None:
    if argv and argv[0] == "make":
        s = make(Path(argv[1]), int(argv[2]), argv[3:])
        a = s["animation"]
        print(f"{len(a['pieces'])} pieces fell; animation {a['duration_s']:.1f} s; rigid {s['rigid_s']:.2f} s; fall dynamics {s['fall_dynamics_s']:.2f} s")
        return
    if argv and argv[0] == "frames":
        argv = argv[1:]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from deepweather.preview import render

    run, prefix, times = Path(argv[0]), Path(argv[1]), [float(x) for x in argv[2:]]
    imgs = []
    for t in times:
        img = render(*triangles_at(run / "animation.glb", t), size=(640, 640), yaw=-35.0, pitch=12.0)
        plt.imsave(f"{prefix}-{t:g}.png", np.clip(img, 0, 1))
        imgs.append(img)
    fig, axes = plt.subplots(1, len(imgs), figsize=(3.2 * len(imgs), 3.4))
    for ax, img, t in zip(np.atleast_1d(axes), imgs, times):
        ax.imshow(np.clip(img, 0, 1))
        ax.set_title(f"t = {t:g} s", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(f"{prefix}.png", dpi=110)


if __name__ == "__main__":
    main(sys.argv[1:])
