"""Every malformed input in tests/bad_inputs/ gives exit status 2 and one line naming the
problem: no traceback, no panic, no partial output folder."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent / "bad_inputs"
EXPECTED = json.loads((HERE / "EXPECTED.json").read_text())


def test_corpus_is_large_and_complete():
    files = {p.name for p in HERE.iterdir() if p.name != "EXPECTED.json"}
    assert len(files) >= 40
    assert files == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bad_input_exits_2_with_one_line(tmp_path, name):
    out = tmp_path / "out"
    path = HERE / name
    r = subprocess.run([sys.executable, "-m", "deepweather", "run", str(path), "--out", str(out), "-q"], capture_output=True, text=True)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "panicked" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"error: {path}: ")
    assert EXPECTED[name] in lines[0], lines[0]
    assert not out.exists(), "no partial output folder"
