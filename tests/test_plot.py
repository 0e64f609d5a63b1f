"""``deepweather plot``: the stats over time and cross-sections, as PNGs that show something;
missing stats columns are skipped and named."""

import csv
import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("vtk")
import matplotlib.image as mpimg  # noqa: E402

from deepweather import fields, plot  # noqa: E402


def not_blank(png):
    img = mpimg.imread(png)[..., :3]
    return img.std() > 0.05 and img.shape[0] > 100 and img.shape[1] > 100


def test_plot_writes_stats_and_sections(outputs_run, tmp_path):
    res = plot.plot_run(outputs_run, tmp_path)
    names = sorted(p.name for p in res.written)
    assert "stats.png" in names
    assert sum(n.startswith("section_") and n.endswith("_000020.png") for n in names) == 2
    for p in res.written:
        assert not_blank(p), p


def test_missing_columns_are_skipped_and_named(outputs_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(outputs_run, run)
    rows = list(csv.reader(open(run / "stats.csv")))
    has_rust = "rust_volume_l" in rows[0]
    res = plot.plot_run(run, tmp_path / "a", sections=["x=0.08"])
    assert any("rust_volume_l" in s for s in res.skipped) != has_rust
    # A run that has the column (as the reactions stage will write) plots it.
    if not has_rust:
        rows[0].append("rust_volume_l")
        for i, r in enumerate(rows[1:]):
            r.append(str(0.001 * i))
        with open(run / "stats.csv", "w", newline="") as f:
            csv.writer(f).writerows(rows)
    res = plot.plot_run(run, tmp_path / "b", sections=["x=0.08"])
    assert not any("rust_volume_l" in s for s in res.skipped)


def test_section_puts_the_exterior_at_z_0_and_the_wall_behind(outputs_run):
    """An x-section shows depth z across (air in front, z < 0, then the plaster of the
    exterior layer) and height y upwards."""
    f = fields.read_vti(outputs_run / "fields" / "000000.vti")
    slices, hv, ext, at = plot.section_slices(f, 0, 0.08)
    assert hv == (2, 1)
    mat = slices["material"]
    z = f.axis(2)
    assert mat.shape == (len(f.axis(1)), len(z))  # rows: y, columns: z
    front = np.argmax(z > 0)
    assert (mat[:, z < 0] == -1).all()
    assert (mat[:, front] == f.material_names.index("lime_plaster")).all()
    np.testing.assert_allclose(ext[:2], [z[0] - f.h / 2, z[-1] + f.h / 2])


def test_plot_command_errors_are_one_line_with_status_2(tmp_path, outputs_run):
    for args in ([str(tmp_path / "nothing")], [str(outputs_run), "--section", "q=1"], [str(outputs_run), "--frame", "7"]):
        r = subprocess.run([sys.executable, "-m", "deepweather", "plot", *args, "-o", str(tmp_path / "p")], capture_output=True, text=True)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
