"""What an environment may offer beyond :class:`~partaware.envs.VecEnv`, declared rather than guessed.

Code above the env layer asks ``isinstance(env, ReportsPositions)`` (a runtime-checkable Protocol: the
methods exist) instead of ``hasattr(env, "positions")``, and reads an env's geometry from its own
:class:`Geometry` instead of testing for a maze's attributes. Each env carries its own facts:

- :class:`ReportsPositions`: the agent's position (and room) now and in frame pixels (SpriteMaze, the RAM
  backend);
- :class:`SavesState`: ``get_state``/``set_state`` for a bit-for-bit resume (SpriteMaze);
- :class:`HasGeometry`: how positions lie on the 84x84 picture, the bins that count them, and whether the
  game has rooms (SpriteMaze, the RAM backend); an env without it has the default :data:`PIXELS`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np


class Positions(NamedTuple):
    """The agent's position in every env of a batch: what ``positions()`` returns, for every env."""

    #: (N, 2) ``(y, x)``, in the env's position units (:attr:`Geometry.extent` of them across the picture)
    position: np.ndarray
    #: int64 (N,): the room (0 for every env of a game without rooms)
    room: np.ndarray


@dataclasses.dataclass(frozen=True)
class Geometry:
    """How an env's positions lie on its 84x84 picture: position ``p`` is at pixel
    ``offset + (p + (0.5 if cells else 0)) * span / extent``."""

    #: position units across the picture's mapped part (a maze's side in cells; 84 for pixel positions)
    extent: float = 84.0
    #: the pixel where position 0 begins (a maze's wall margin)
    offset: float = 0.0
    #: pixels that ``extent`` position units cover
    span: float = 84.0
    #: positions are cell indices (their centre is half a unit in), not continuous pixel coordinates
    cells: bool = False
    #: side of the coverage metric's cells, in position units (metrics.Coverage)
    coverage_cell: float = 1.0
    #: side of the visit counts' bins, in position units (metrics.VisitCounts; a heat map draws them)
    visit_bin: float = 2.0
    #: the game has rooms (positions() reports them; heat maps draw one room at a time)
    has_rooms: bool = False

    @property
    def cell_px(self) -> float:
        """Pixels of one position unit."""
        return self.span / self.extent


#: The geometry of an env that says nothing: positions, if any, in 84x84 pixels; no rooms.
PIXELS = Geometry()


@runtime_checkable
class ReportsPositions(Protocol):
    """An env that knows where the agent is (step infos then carry ``"position"`` and ``"final_position"``)."""

    def positions(self) -> Positions:
        """The agent's current position and room in each env."""
        ...

    def frame_positions(self, position: np.ndarray) -> np.ndarray:
        """``info["position"]`` (N, 2) -> float32 (N, 2) ``(y, x)`` in 84x84 frame pixels (what an oracle
        bonus reads)."""
        ...


@runtime_checkable
class SavesState(Protocol):
    """An env whose dynamic state can be saved and restored, so that a resumed run continues bit for bit."""

    def get_state(self) -> dict[str, Any]: ...

    def set_state(self, state: dict[str, Any]) -> None: ...


@runtime_checkable
class HasGeometry(Protocol):
    """An env that says how its positions map onto its picture (heat maps, visit counts, coverage)."""

    def geometry(self) -> Geometry: ...


def geometry_of(env: Any) -> Geometry:
    """An env's own geometry, or :data:`PIXELS` for one that declares none."""
    return env.geometry() if isinstance(env, HasGeometry) else PIXELS
