"""SpriteMaze: a small synthetic pixel maze for testing exploration bonuses.

Why this exists: ALE games are slow and their "interesting parts" are not known
exactly, so an exploration bonus (attention IDM + discrete code + RND) is hard to
debug on them. SpriteMaze is a scene whose parts are known by construction:

* a fixed, textured, static background (mid-gray noise floor, darker walls),
* a small bright *agent sprite* (3x3 px at 84x84) that is the only thing the actions
  control, drawn at the centre of the agent's maze cell,
* a few *distractor blobs* of similar size and brightness that wander on their own,
  independent of the actions (the classic "noisy TV" for a novelty bonus: a good
  controllable-part bonus should ignore them),
* a sparse reward +1 at the goal cell (the corner opposite the start), which ends
  the episode.

The batch of ``N`` mazes is stepped with numpy array operations (no per-env Python
loop), and the class follows the trainer's vector-env protocol that is also used for
ALE (``reset(seed)``, ``step(actions)`` with same-step autoreset, ``rgb()``,
``settings()``, ``get_state()``/``set_state()``, ``close()``).

Layout: all N envs share one maze generated from ``layout_seed`` (a "perfect" maze
from a randomised depth-first search, so every cell -- in particular the goal -- is
reachable from the start; of ``layout_candidates`` such mazes the one with the longest
start->goal path is kept; ``loop_fraction`` optionally knocks out extra walls to add
loops). Start is cell (0, 0) (top left), goal is (maze_size-1, maze_size-1).

Gray picture geometry (84x84): ``cell_px = 84 // maze_size`` pixels per cell (12 for
the default 7), the maze is centred with a margin of ``(84 - maze_size*cell_px)//2``
pixels (drawn as wall). A closed side of a cell is its 1-px border, so a wall between
two cells is 2 px thick; cell corners are always wall ("posts").

A gymnasium single env ``SpriteMazeEnv`` (id ``"partaware/SpriteMaze-v0"``) wraps a
1-env batch; it is registered when this module is imported.
"""

from .env import ENV_ID, FRAME_STACK, SpriteMazeEnv, SpriteMazeVecEnv, register_sprite_maze
from .layout import ACTION_MEANINGS
from .render import AGENT_LEVEL, GOAL_LEVEL, OBS_SIZE, RGB_SIZE

__all__ = [
    "SpriteMazeVecEnv",
    "SpriteMazeEnv",
    "register_sprite_maze",
    "ENV_ID",
    "ACTION_MEANINGS",
    "AGENT_LEVEL",
    "GOAL_LEVEL",
    "OBS_SIZE",
    "RGB_SIZE",
    "FRAME_STACK",
]

register_sprite_maze()
