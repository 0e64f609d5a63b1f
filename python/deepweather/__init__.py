"""deepweather — deep weathering of building walls.

Rain soaks into plaster, brick and concrete; iron inside rusts and trapped water freezes;
the swelling products push the wall apart; springs between voxels break into cracks; loose
plaster, concrete and bricks fall off (Verhulst et al., *Deep weathering effects*, 2023).

    >>> import deepweather as dw
    >>> sim = dw.Simulation(dw.presets.load("small-wall"), seed=1)
    >>> sim.step(10)
    >>> sim.stats()["step"]
    10.0
"""

from deepweather._core import CheckpointError, DeepweatherError, NumericalError, OutputError, SceneError, __version__
from deepweather.scene import Scene
from deepweather.simulation import STAGES, MATERIALS, Simulation
from deepweather import presets

__all__ = [
    "CheckpointError",
    "DeepweatherError",
    "NumericalError",
    "OutputError",
    "SceneError",
    "Scene",
    "Simulation",
    "STAGES",
    "MATERIALS",
    "presets",
    "__version__",
]
