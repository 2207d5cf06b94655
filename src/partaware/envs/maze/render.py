"""SpriteMaze's pictures: the static textured background (drawn once) and the sprites drawn over it,
as 84x84 gray frames and 160x160 RGB renders, for a whole batch at once with numpy fancy indexing."""

from __future__ import annotations

import numpy as np

OBS_SIZE = 84  # gray observation side (pixels)
RGB_SIZE = 160  # RGB render side (pixels)

# Gray levels. Kept fixed (not constructor parameters) so that the agent sprite is
# always the *unique* brightest thing in the picture: tests and debugging tools can
# locate it with ``obs == AGENT_LEVEL``.
AGENT_LEVEL = 255
GOAL_LEVEL = 180  # goal marker (a ring inside the goal cell)
FLOOR_LEVEL = 112  # mean of the floor texture ("mid-gray noise")
WALL_LEVEL = 44  # mean of the wall texture (darker than any floor pixel)
WALL_NOISE = 8  # walls have a little texture too, +-8

# RGB colours (same scene as the gray picture; agent in a distinct colour).
_AGENT_RGB = (255, 40, 40)  # red
_GOAL_RGB = (60, 210, 60)  # green
# Distractors cycle through these; chosen with roughly the brightness of the agent
# so that colour, not luminance, is what distinguishes them in the RGB render.
_DISTRACTOR_RGB = ((60, 220, 255), (255, 80, 255), (255, 200, 40), (235, 235, 235))


class MazeRenderer:
    """Draws one maze layout: ``cell_px`` pixels per cell, the maze centred with ``margin_px`` of wall.

    A closed side of a cell is its 1-px border, so a wall between two cells is 2 px thick; cell corners
    are always wall ("posts"). The agent sprite sits at the centre of its cell, inside that border.
    """

    def __init__(
        self,
        open_: np.ndarray,
        goal: tuple[int, int],
        sprite_size: int,
        num_distractors: int,
        distractor_brightness: int,
        seed_texture: int,
        texture_noise: int,
    ) -> None:
        self._open = open_
        self.maze_size = open_.shape[0]
        self.goal = goal
        self.cell_px = OBS_SIZE // self.maze_size
        self.margin_px = (OBS_SIZE - self.maze_size * self.cell_px) // 2
        self.sprite_size = sprite_size
        self.num_distractors = num_distractors
        self.distractor_brightness = distractor_brightness
        self.seed_texture = seed_texture
        self.texture_noise = texture_noise
        self._bg_gray, self._bg_rgb = self._make_background()
        # Precomputed index helpers for the vectorised sprite drawing.
        k, s = num_distractors, sprite_size
        self._sprite_off = np.arange(s)
        self._inset = (self.cell_px - s) // 2  # sprite top-left offset inside a cell
        rgb_idx = (np.arange(RGB_SIZE) * OBS_SIZE) // RGB_SIZE  # nearest upsample source
        self._rgb_flat_idx = (rgb_idx[:, None] * OBS_SIZE + rgb_idx[None, :]).ravel()
        self._dis_rgb = np.array([_DISTRACTOR_RGB[i % len(_DISTRACTOR_RGB)] for i in range(k)], dtype=np.uint8).reshape(
            k, 3
        )

    def cell_bounds(self, row: int, col: int) -> tuple[int, int, int, int]:
        """Pixel box ``(y0, y1, x0, x1)`` (half-open) of a cell in the 84x84 picture."""
        y0 = self.margin_px + row * self.cell_px
        x0 = self.margin_px + col * self.cell_px
        return y0, y0 + self.cell_px, x0, x0 + self.cell_px

    def _make_background(self) -> tuple[np.ndarray, np.ndarray]:
        """Static gray (84, 84) and RGB (3, 84, 84) backgrounds: texture, walls, goal.

        Drawn once; every step copies it and draws the sprites on top, which is what
        makes the batch render cheap.
        """
        rng = np.random.default_rng(self.seed_texture)
        nz = self.texture_noise
        floor = rng.integers(FLOOR_LEVEL - nz, FLOOR_LEVEL + nz + 1, size=(OBS_SIZE, OBS_SIZE))
        wall = rng.integers(WALL_LEVEL - WALL_NOISE, WALL_LEVEL + WALL_NOISE + 1, size=(OBS_SIZE, OBS_SIZE))
        is_floor = np.zeros((OBS_SIZE, OBS_SIZE), dtype=bool)
        cp = self.cell_px
        for r in range(self.maze_size):
            for c in range(self.maze_size):
                y0, y1, x0, x1 = self.cell_bounds(r, c)
                is_floor[y0 + 1 : y1 - 1, x0 + 1 : x1 - 1] = True
                # Open sides: the border pixels (minus the corner posts) become floor.
                if self._open[r, c, 1]:
                    is_floor[y0, x0 + 1 : x1 - 1] = True
                if self._open[r, c, 2]:
                    is_floor[y1 - 1, x0 + 1 : x1 - 1] = True
                if self._open[r, c, 3]:
                    is_floor[y0 + 1 : y1 - 1, x0] = True
                if self._open[r, c, 4]:
                    is_floor[y0 + 1 : y1 - 1, x1 - 1] = True
        gray = np.where(is_floor, floor, wall)
        # Goal marker: a 1-px ring inset by 1 px from the cell interior; it is not
        # part of the sprite area ((cp - s)//2 inset), so it never hides the agent.
        y0, y1, x0, x1 = self.cell_bounds(*self.goal)
        ring = np.zeros_like(is_floor)
        ring[y0 + 2 : y1 - 2, x0 + 2 : x1 - 2] = True
        if cp - 6 > 0:
            ring[y0 + 3 : y1 - 3, x0 + 3 : x1 - 3] = False
        gray = np.where(ring, GOAL_LEVEL, gray).astype(np.uint8)

        # Colour: brownish floor, bluish walls, green goal ring, all from the same
        # texture so that the RGB render is the same scene as the gray one.
        g = gray.astype(np.float32)
        floor_rgb = np.stack([g * 1.0, g * 0.85, g * 0.65])
        wall_rgb = np.stack([g * 0.6, g * 0.7, g * 1.6])
        rgb = np.where(is_floor[None], floor_rgb, wall_rgb)
        rgb = np.where(ring[None], np.array(_GOAL_RGB, np.float32)[:, None, None], rgb)
        rgb = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
        return gray, rgb

    def _sprite_index(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fancy indices (B,1,1), (B,s,1), (B,1,s) of the agent sprite for cells ``pos`` (B,2)."""
        top = self.margin_px + pos * self.cell_px + self._inset  # (B, 2) pixel top-left
        rows = top[:, 0, None] + self._sprite_off  # (B, s)
        cols = top[:, 1, None] + self._sprite_off
        b = np.arange(pos.shape[0])[:, None, None]
        return b, rows[:, :, None], cols[:, None, :]

    def _dis_index(self, dis_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fancy indices (B,1,1,1), (B,K,s,1), (B,K,1,s) of distractor pixels."""
        rows = dis_pos[:, :, 0, None] + self._sprite_off  # (B, K, s)
        cols = dis_pos[:, :, 1, None] + self._sprite_off
        b = np.arange(dis_pos.shape[0])[:, None, None, None]
        return b, rows[:, :, :, None], cols[:, :, None, :]

    def draw_gray(self, out: np.ndarray, pos: np.ndarray, dis_pos: np.ndarray) -> None:
        """Render into ``out`` (B, 84, 84) uint8 (may be a strided view of the stack).

        Draw order background -> distractors -> agent: the agent is on top so it is
        always fully visible (exactly sprite_size**2 pixels at AGENT_LEVEL).
        """
        np.copyto(out, self._bg_gray)  # broadcasts (84,84) over B
        if self.num_distractors:
            out[self._dis_index(dis_pos)] = self.distractor_brightness
        out[self._sprite_index(pos)] = AGENT_LEVEL

    def render_rgb(self, pos: np.ndarray, dis_pos: np.ndarray) -> np.ndarray:
        """uint8 (B, 3, 160, 160) colour render for agent cells ``pos`` (B,2)."""
        bsz = pos.shape[0]
        img = np.empty((bsz, 3, OBS_SIZE, OBS_SIZE), dtype=np.uint8)
        np.copyto(img, self._bg_rgb)
        # Channel-first fancy indices: prepend a channel axis to the pixel indices.
        ch = np.arange(3)
        if self.num_distractors:
            b, r, c = self._dis_index(dis_pos)  # (B,1,1,1), (B,K,s,1), (B,K,1,s)
            img[b[..., None], ch[:, None, None, None], r[:, None], c[:, None]] = self._dis_rgb.T[
                None, :, :, None, None
            ]  # (1,3,K,1,1) vs (B,3,K,s,s)
        b, r, c = self._sprite_index(pos)  # (B,1,1), (B,s,1), (B,1,s)
        img[b[..., None], ch[:, None, None], r[:, None], c[:, None]] = np.array(_AGENT_RGB, dtype=np.uint8)[
            :, None, None
        ]
        # Nearest-neighbour upsample 84 -> 160 (the same scene at its own scale) as one
        # np.take over the flattened picture: it yields a C-contiguous result directly
        # (chained fancy indexing on the last axis gave a strided array whose
        # ascontiguousarray copy cost ~3x more).
        flat = np.take(img.reshape(bsz, 3, OBS_SIZE * OBS_SIZE), self._rgb_flat_idx, axis=2)
        return flat.reshape(bsz, 3, RGB_SIZE, RGB_SIZE)
