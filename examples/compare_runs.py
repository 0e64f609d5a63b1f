"""Runs of one scene that differ in one setting, side by side (docs/PERFORMANCE.md, "What the
iteration cap decides"): a table of their cost and outcome, and a PNG of fallen voxels, broken
springs, rust and the springs stage's time per step against the step.

    python examples/compare_runs.py KEY PNG RUN_DIR [RUN_DIR ...]

KEY is the dotted scene key the runs differ in (e.g. ``mechanics.iterations``), read from
each run's ``scene.toml``; each RUN_DIR is the output folder of a ``deepweather run``, e.g.

    for n in 4 8 16 32; do
      deepweather run standard-wall --threads 2 --out runs/it$n -q --set mechanics.iterations=$n
    done
    python examples/compare_runs.py mechanics.iterations docs/images/iterations-standard-wall.png runs/it*
"""

from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path

import numpy as np

from deepweather.plot import read_stats

# (column of stats.csv, panel title, y label)
PANELS = [
    ("fallen_voxels", "Fallen voxels", "voxels"),
    ("springs_broken", "Broken springs", "springs"),
    ("rust_volume_l", "Rust", "volume, L"),
    ("ms_springs", "Springs stage per step (mean of 50)", "ms"),
]


def setting(run: Path, key: str):
    with open(run / "scene.toml", "rb") as f:
        node = tomllib.load(f)
    for part in key.split("."):
        node = node[part]
    return node


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    key, png, runs = argv[0], Path(argv[1]), [Path(a) for a in argv[2:]]
    for r in runs:
        for f in ("stats.csv", "summary.json", "scene.toml"):
            if not (r / f).is_file():
                print(f"error: {r / f}: not found (each RUN_DIR must be a finished run's folder)", file=sys.stderr)
                return 2
    try:
        rows = sorted(((setting(r, key), r) for r in runs), key=lambda x: x[0])
    except (KeyError, TypeError):
        print(f"error: {key}: not a key of every run's scene.toml (a dotted path, e.g. mechanics.iterations)", file=sys.stderr)
        return 2
    print(f"| {key} | wall (s) | springs stage (s) | median step (ms) | first fall (step) | fallen at 500 / 1000 / end | broken springs | rust (L) | digest |")
    print("|---|---|---|---|---|---|---|---|---|")
    data = []
    for value, r in rows:
        st = read_stats(r / "stats.csv")
        s = json.loads((r / "summary.json").read_text())
        steps = st["step"].astype(int)
        fallen = st["fallen_voxels"]
        first = int(steps[np.argmax(fallen > 0)]) if (fallen > 0).any() else None
        at = lambda n: int(fallen[steps == n][0]) if (steps == n).any() else "-"  # noqa: E731
        print(
            f"| {value} | {s['wall_s']:.1f} | {s['stage_s']['springs']:.1f} | {s['median_step_ms']:.1f} | {first} | "
            f"{at(500)} / {at(1000)} / {int(fallen[-1])} | {int(st['springs_broken'][-1])} | "
            f"{st['rust_volume_l'][-1]:.3f} | {s['digest']} |"
        )
        data.append((value, st))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for ax, (col, title, ylabel) in zip(axes.flat, PANELS):
        for value, st in data:
            y = st[col]
            if col.startswith("ms_"):
                y = np.convolve(y, np.ones(50) / 50, mode="same")
            ax.plot(st["step"], y, label=f"{key.split('.')[-1]} = {value}", lw=1.2)
        ax.set_title(title)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("step")
    axes[0, 0].legend()
    first_line = (rows[0][1] / "scene.toml").read_text().split("\n", 1)[0]
    source = first_line.split("(source: ")[-1].rstrip(").") if "(source: " in first_line else rows[0][1].name
    fig.suptitle(f"{source}: runs that differ in {key}")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
