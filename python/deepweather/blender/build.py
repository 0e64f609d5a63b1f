"""``deepweather blender build-extension``: the add-on as a Blender 4.2+ extension zip.

The zip holds ``blender_manifest.toml``, the add-on (``addon/`` of this package) and, under
``wheels/``, the wheels Blender installs for it. By default that is deepweather itself,
repacked from this installation (same files, a fresh RECORD), so no compiler is needed; Blender
brings numpy. ``--wheel`` bundles other wheels instead (for another platform, say).
"""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata
import io
import re
import zipfile
from pathlib import Path

ADDON_DIR = Path(__file__).with_name("addon")
EXTENSION_ID = "deepweather"

PLATFORM_OF_TAG = {"linux_x86_64": "linux-x64", "manylinux": "linux-x64", "musllinux": "linux-x64", "win_amd64": "windows-x64", "macosx": "macos-arm64"}


def manifest(version: str, wheels: list[str], platforms: list[str]) -> str:
    """The ``blender_manifest.toml`` text."""
    q = lambda xs: "[" + ", ".join(f'"{x}"' for x in xs) + "]"  # noqa: E731
    return f'''schema_version = "1.0.0"

id = "{EXTENSION_ID}"
version = "{version}"
name = "Deep Weathering"
tagline = "Weather a wall: rain, rust, ice, cracks and falling plaster and bricks"
maintainer = "deepweather developers"
type = "add-on"
tags = ["Modeling", "Physics", "Simulation"]
blender_version_min = "4.2.0"
license = ["SPDX:MIT"]
platforms = {q(platforms)}
wheels = {q(wheels)}

[permissions]
files = "Writes the snapshots of a weathering run to a temporary folder"
'''


def repack_installed_wheel(dest: Path) -> Path:
    """A wheel of the installed deepweather: the package folder as imported (compiled core
    included; an editable install works too) and the distribution's METADATA and WHEEL."""
    import deepweather

    dist = importlib.metadata.distribution("deepweather")
    wheel_meta = dist.read_text("WHEEL") or ""
    tags = re.findall(r"^Tag:\s*(\S+)", wheel_meta, re.M)
    if not tags:
        raise RuntimeError("the installed deepweather has no WHEEL tag; build with --wheel PATH")
    pkg = Path(deepweather.__file__).parent
    files = sorted(p for p in pkg.rglob("*") if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".pyo"))
    if not any(p.name.startswith("_core") and p.suffix in (".so", ".pyd") for p in files):
        raise RuntimeError(f"{pkg}: no compiled core (_core.*.so); install deepweather with pip first")
    info = f"deepweather-{dist.version}.dist-info"
    entries = [(f"deepweather/{p.relative_to(pkg).as_posix()}", p.read_bytes()) for p in files]
    entries += [(f"{info}/METADATA", (dist.read_text("METADATA") or "").encode()), (f"{info}/WHEEL", wheel_meta.encode())]
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / f"deepweather-{dist.version}-{tags[0]}.whl"
    record = []
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for arc, data in entries:
            z.writestr(arc, data)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            record.append(f"{arc},sha256={digest},{len(data)}")
        record.append(f"{info}/RECORD,,")
        z.writestr(f"{info}/RECORD", "\n".join(record) + "\n")
    return out


def platforms_of(wheels: list[Path]) -> list[str]:
    found = []
    for w in wheels:
        tag = w.stem.split("-")[-1]
        for key, plat in PLATFORM_OF_TAG.items():
            if key in tag and plat not in found:
                found.append(plat)
    return found or ["linux-x64"]


def build_extension(out: str | Path, wheels: list[Path] | None = None, console=None) -> Path:
    """Writes ``out/deepweather-VERSION.zip``; returns its path."""
    from deepweather import __version__

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stage = out / ".wheels"
    if wheels:
        wheels = [Path(w) for w in wheels]
        for w in wheels:
            if not w.exists() or w.suffix != ".whl":
                raise FileNotFoundError(f"--wheel {w}: no such .whl file")
    else:
        wheels = [repack_installed_wheel(stage)]
    z_path = out / f"{EXTENSION_ID}-{__version__}.zip"
    names = [f"./wheels/{w.name}" for w in wheels]
    with zipfile.ZipFile(z_path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("blender_manifest.toml", manifest(__version__, names, platforms_of(wheels)))
        for p in sorted(ADDON_DIR.glob("*.py")):
            z.write(p, p.name)
        for w in wheels:
            z.write(w, f"wheels/{w.name}")
    for w in stage.glob("*.whl") if stage.exists() else []:
        w.unlink()
    if stage.exists():
        stage.rmdir()
    if console is not None:
        console.print(f"bundled {', '.join(w.name for w in wheels)}", highlight=False)
    return z_path


def read_manifest(zip_path: str | Path) -> dict:
    """The parsed manifest of an extension zip (for checks)."""
    import tomllib

    with zipfile.ZipFile(zip_path) as z:
        return tomllib.load(io.BytesIO(z.read("blender_manifest.toml")))
