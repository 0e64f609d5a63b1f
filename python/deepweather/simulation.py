"""The :class:`Simulation`: a thin wrapper over the Rust core with numpy state arrays."""

from __future__ import annotations

import os

import numpy as np

from deepweather import _core
from deepweather.scene import Scene

STAGES: tuple[str, ...] = tuple(_core.stage_names())
"""The nine stages of the loop, in order (DESIGN §4)."""

MATERIALS: tuple[str, ...] = tuple(_core.material_names())
"""Material names; ``Simulation.materials`` holds indices into this tuple."""


class Simulation:
    """A run of a :class:`Scene`.

    ``seed`` overrides the scene's seed; ``threads`` (default: the scene's, 0 = all cores)
    changes speed, never results.
    """

    def __init__(self, scene: Scene, seed: int | None = None, threads: int | None = None):
        if isinstance(scene, (str, os.PathLike)):
            scene = Scene.load(scene)
        self.scene = scene
        self._core = _core.Simulation(scene._core, seed=seed, threads=threads or 0)

    @classmethod
    def from_checkpoint(cls, scene: Scene, path: str | os.PathLike, threads: int | None = None) -> "Simulation":
        """Continues a run from a checkpoint written by :meth:`save_checkpoint` for ``scene``."""
        self = cls.__new__(cls)
        self.scene = scene
        self._core = _core.Simulation.from_checkpoint(scene._core, os.fspath(path), threads=threads or 0)
        return self

    def save_checkpoint(self, path: str | os.PathLike) -> None:
        """Writes the whole state to ``path`` atomically (magic, version, scene hash, CRC-32)."""
        self._core.save_checkpoint(os.fspath(path))

    def step(self, n: int = 1) -> None:
        """Advances ``n`` steps (the GIL is released meanwhile).

        Raises :class:`~deepweather.NumericalError` after the step in which a stage produced
        a non-finite value; the value has been quarantined, but the state no longer follows
        the model, so no checkpoint of it is written (:attr:`numerical_error` keeps the details).
        """
        self._core.step(int(n))

    @property
    def numerical_error(self) -> dict | None:
        """The first non-finite value caught, or None: ``message``, ``stage``, ``step``,
        ``quantity``, ``voxel``, ``cell`` (ix, iy, kz), ``material``, ``parameters``."""
        return self._core.numerical_error

    @property
    def check_seconds(self) -> float:
        """Seconds spent in the numerical checks after the stages (all steps)."""
        return self._core.check_seconds

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._core.time

    @property
    def step_index(self) -> int:
        return self._core.step_index

    @property
    def threads(self) -> int:
        return self._core.threads

    @property
    def generate_s(self) -> float:
        """Seconds the generator took."""
        return self._core.generate_s

    @property
    def voxel_count(self) -> int:
        return self._core.voxel_count

    @property
    def initial_voxel_count(self) -> int:
        """Voxels at generation."""
        return self._core.initial_voxel_count

    @property
    def spring_count(self) -> int:
        return self._core.spring_count

    @property
    def bytes_per_voxel(self) -> float:
        return self._core.bytes_per_voxel

    @property
    def bricks(self) -> int:
        return self._core.bricks

    @property
    def lattice_dims(self) -> tuple[int, int, int, int]:
        return self._core.lattice_dims

    @property
    def materials(self) -> np.ndarray:
        """Material index per voxel (into :data:`MATERIALS`), uint8."""
        return self._core.materials

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) float32 positions, patch axes (x across, y up, z into the wall), m."""
        return self._core.positions

    @property
    def velocities(self) -> np.ndarray:
        return self._core.velocities

    @property
    def saturation(self) -> np.ndarray:
        """Water saturation per voxel, 0–1."""
        return self._core.saturation

    @property
    def growth(self) -> np.ndarray:
        return self._core.growth

    @property
    def energy(self) -> np.ndarray:
        return self._core.energy

    @property
    def fixed(self) -> np.ndarray:
        """Whether each voxel is fixed (bool)."""
        return self._core.fixed

    @property
    def fallen(self) -> np.ndarray:
        """Whether each voxel has fallen (bool)."""
        return self._core.fallen

    @property
    def flags(self) -> np.ndarray:
        return self._core.flags

    @property
    def pieces(self) -> np.ndarray:
        """Brick id per voxel (0 = none)."""
        return self._core.pieces

    @property
    def cells(self) -> np.ndarray:
        """(N, 3) home lattice cell (ix, iy, kz) per voxel."""
        return self._core.cells

    @property
    def spring_masks(self) -> np.ndarray:
        """Intact-spring bits per voxel (uint32): bit k for the neighbour at lattice offset k."""
        return self._core.spring_masks

    def stats(self) -> dict[str, float]:
        """The current ``stats.csv`` row as a dict (column → value)."""
        return dict(self._core.stats_row())

    def stage_seconds(self) -> dict[str, float]:
        """Total wall-clock seconds spent in each stage so far."""
        return dict(self._core.stage_seconds())

    def voxel_counts(self) -> dict[str, int]:
        """Voxels in the wall per material."""
        row = self.stats()
        return {m: int(row[f"voxels_{m}"]) for m in MATERIALS}

    def digest(self) -> str:
        """A digest of the whole state (16 hex digits): equal digests, identical states."""
        return self._core.digest()

    def export_glb(self, path: str | os.PathLike, hide: list[str] | tuple[str, ...] = ()) -> None:
        """Writes the voxel surface mesh (Y-up, exterior facing +Z, one material per type);
        materials in ``hide`` are left out as if they were air (a cutaway)."""
        self._core.export_glb(os.fspath(path), list(hide))

    def fall_tracks(self, finish: bool = False) -> list[dict]:
        """Animated falls (``simulation.animate_falls``): the motion of every fallen piece on the
        animation timeline so far (with ``finish``: until every piece rests). See
        ``_core.Simulation.fall_tracks``; empty when falls are not animated."""
        return self._core.fall_tracks(finish)

    def __repr__(self) -> str:
        return f"Simulation({self.scene.source!r}, step={self.step_index}, voxels={self.voxel_count})"
