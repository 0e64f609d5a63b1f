"""The presets shipped with deepweather (``examples/scenes/*.toml``, compiled into the core)."""

from __future__ import annotations

from deepweather import _core
from deepweather.scene import Scene


def names() -> list[str]:
    """Preset names."""
    return [n for n, _ in _core.presets()]


def describe() -> list[tuple[str, str]]:
    """(name, one-line description) of each preset."""
    return list(_core.presets())


def load(name: str, overrides=None) -> Scene:
    """The preset ``name`` as a :class:`~deepweather.Scene`."""
    return Scene.from_preset(name, overrides)
