"""Scenes: TOML files or presets, with ``--set KEY=VALUE`` overrides.

Parsing and validation happen in the Rust core; this module reads files and names them in
error messages (``FILE: key.path: what is wrong and what is allowed``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from deepweather import _core
from deepweather._core import SceneError


def parse_overrides(items: Iterable[str] | None) -> list[tuple[str, str]]:
    """``["simulation.dt=0.5", ...]`` → ``[("simulation.dt", "0.5"), ...]``."""
    out = []
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SceneError(f"--set {item}: expected KEY=VALUE, e.g. simulation.dt=0.5", "--set")
        out.append((key.strip(), value.strip()))
    return out


def _overrides(overrides) -> list[tuple[str, str]]:
    if overrides is None:
        return []
    if isinstance(overrides, dict):
        return [(str(k), _toml_value(v)) for k, v in overrides.items()]
    return [(k, v) if isinstance(v, str) else (k, _toml_value(v)) for k, v in overrides]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


class Scene:
    """A validated scene. Build one with :meth:`from_toml`, :meth:`from_preset` or :meth:`load`."""

    def __init__(self, core: _core.Scene, source: str):
        self._core = core
        self.source = source

    @classmethod
    def from_toml(cls, path: str | os.PathLike, overrides=None) -> "Scene":
        """Reads and validates the scene file at ``path``."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except IsADirectoryError:
            raise SceneError(f"{path}: is a directory, not a scene file", "(file)") from None
        except OSError as e:
            raise SceneError(f"{path}: cannot read: {e.strerror}", "(file)") from None
        try:
            core = _core.Scene.from_toml_bytes(data, _overrides(overrides))
        except SceneError as e:
            raise SceneError(f"{path}: {e.args[0]}", e.args[1]) from None
        return cls(core, str(path))

    @classmethod
    def from_preset(cls, name: str, overrides=None) -> "Scene":
        """The preset ``name`` (see ``deepweather presets``)."""
        try:
            core = _core.Scene.preset(name, _overrides(overrides))
        except SceneError as e:
            msg = e.args[0]
            if not msg.startswith("(preset)"):
                msg = f"{name} (preset): {msg}"
            raise SceneError(msg, e.args[1]) from None
        return cls(core, name)

    @classmethod
    def load(cls, scene_or_preset: str | os.PathLike, overrides=None) -> "Scene":
        """A preset name or a path to a TOML file."""
        s = str(scene_or_preset)
        if s in {name for name, _ in _core.presets()}:
            return cls.from_preset(s, overrides)
        if not s.endswith(".toml") and not Path(s).exists():
            names = ", ".join(n for n, _ in _core.presets())
            raise SceneError(f"{s}: no such scene file or preset (presets: {names})", "(file)")
        return cls.from_toml(s, overrides)

    def to_toml(self) -> str:
        """The fully resolved scene as TOML, every default written out."""
        return self._core.to_toml()

    def to_json(self) -> str:
        return self._core.to_json()

    @property
    def description(self) -> str:
        return self._core.description

    @property
    def lattice_dims(self) -> tuple[int, int, int, int]:
        """(nx, ny, nz, margin) lattice cells."""
        return self._core.lattice_dims

    @property
    def h(self) -> float:
        return self._core.h

    @property
    def steps(self) -> int:
        return self._core.steps

    @property
    def snapshot_every(self) -> int:
        return self._core.snapshot_every

    @property
    def dt(self) -> float:
        return self._core.dt

    @property
    def seed(self) -> int:
        return self._core.seed

    def memory_estimate_bytes(self) -> int:
        return self._core.memory_estimate_bytes()

    def __repr__(self) -> str:
        nx, ny, nz, _ = self.lattice_dims
        return f"Scene({self.source!r}, {nx}×{ny}×{nz} voxels of {self.h} m)"
