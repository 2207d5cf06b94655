"""ale-py's C++ ``AtariVectorEnv`` with the paper's protocol: the only module that builds ALE's vector env.

Both environment protocols (``TrainConfig.protocol``) run this same env: ``rnd`` (reference RND's) and ``dopamine``
(Dopamine's ``atari_lib.py`` as Taiga et al. ran it) share sticky actions 0.25 per emulator frame, a 4-frame skip
with the max of the last two frames, ALE's own grayscale with an area resize to 84x84 (``AtariPreprocessing``,
atari_lib.py, D-HEAD :347 and :366-370), no no-op starts and no life-loss terminal. They differ in the episode cap
(4,500 against 27,000 agent steps, run_experiment.py:192) and in what the learner makes of a capped episode
(Rainbow stores it as a terminal), so the env records which protocol it runs in :meth:`AtariVecEnv.settings`.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..config import TrainConfig
from ..games import resolve_game

cv2.setNumThreads(1)  # one small image at a time: a thread pool only competes with ALE's threads


class AtariVecEnv:
    """ale-py's C++ ``AtariVectorEnv`` with the paper's protocol (docs/protocol.md, Environment protocol).

    ale-py's vector env emits one observation format. When RGB is needed for the IDM, we ask it for
    the max-pooled native 210x160 RGB frame and derive both views ourselves with OpenCV: the 84x84
    gray stack (luminance, area resize; on average within about one gray level of ALE's own gray
    frame) and the 160x160 RGB frame. Otherwise ALE does all preprocessing in C++.
    """

    def __init__(self, cfg: TrainConfig, with_rgb: bool = False) -> None:
        from ale_py.vector_env import AtariVectorEnv

        self.rom = resolve_game(cfg.game)
        self.protocol = cfg.protocol
        self.num_envs = cfg.num_envs
        self.provides_rgb = with_rgb
        # Every default of AtariVectorEnv that differs from the protocol is set explicitly here.
        self._settings: dict[str, Any] = dict(
            game=self.rom,
            num_envs=cfg.num_envs,
            num_threads=cfg.env_threads,
            repeat_action_probability=cfg.sticky_action_prob,  # sticky actions, per emulator frame (v5)
            frameskip=cfg.frame_skip,
            maxpool=True,  # max over the last two frames of each skip
            noop_max=0,  # no no-op starts (reference RND uses none)
            use_fire_reset=False,
            episodic_life=False,  # game over ends the episode, a lost life does not
            life_loss_info=False,
            reward_clipping=False,  # raw scores come back; the learner clips
            # ALE's own cap, counted in frames, is the episode cap: exactly --max-episode-steps agent steps. (Dopamine
            # at HEAD leaves ALE's 100,000 frames, atari_lib.py:134, which would end a 27,000-step episode at 25,000.)
            max_num_frames_per_episode=cfg.max_episode_steps * cfg.frame_skip,
            full_action_space=False,
            autoreset_mode="SameStep",
        )
        if with_rgb:
            vector_kw = dict(grayscale=False, img_height=210, img_width=160, stack_num=1)
        else:
            vector_kw = dict(grayscale=True, img_height=84, img_width=84, stack_num=4)
        self._settings.update(vector_kw)
        self._env = AtariVectorEnv(**self._settings)
        self.num_actions = int(self._env.single_action_space.n)
        self.action_meanings = [a.name for a in self._env.ale.get_action_set()]
        self._stack = np.zeros((self.num_envs, 4, 84, 84), dtype=np.uint8)
        # Kept height-width-channel as OpenCV writes it; rgb() hands out the (N,3,160,160) view.
        self._rgb_hwc = np.zeros((self.num_envs, 160, 160, 3), dtype=np.uint8)

    def settings(self) -> dict[str, Any]:
        import ale_py

        out = dict(
            self._settings,
            protocol=self.protocol,
            backend="ale_py.vector_env.AtariVectorEnv",
            ale_py_version=ale_py.__version__,
            observation="4x84x84 gray uint8",
            rgb_for_idm=self.provides_rgb,
            sticky_variant="ALE per-frame repeat_action_probability",
            action_meanings=self.action_meanings,
        )
        if self.provides_rgb:
            out["gray_from_rgb"] = "0.299R+0.587G+0.114B, OpenCV area resize 210x160->84x84"
        return out

    # -- RGB path -----------------------------------------------------------------------------
    def _ingest_rgb(self, frames: np.ndarray, reset_mask: np.ndarray) -> np.ndarray:
        """frames (N,1,210,160,3) -> updates the gray stack and the 160x160 RGB frame.

        OpenCV's area resize on uint8 (what ALE itself uses) is about 4x faster here than the same
        arithmetic in torch float32.
        """
        # Same as ALE's own stack: shift, and a reset clears the older frames to zero.
        self._stack[:, :-1] = self._stack[:, 1:]
        self._stack[reset_mask, :-1] = 0
        for i, frame in enumerate(frames[:, 0]):
            self._stack[i, -1] = self._gray84(frame)
            self._rgb_hwc[i] = cv2.resize(frame, (160, 160), interpolation=cv2.INTER_AREA)
        return self._stack.copy()

    @staticmethod
    def _gray84(frame: np.ndarray) -> np.ndarray:
        """(210,160,3) RGB -> (84,84) gray: 0.299 R + 0.587 G + 0.114 B, area resize."""
        return cv2.resize(cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY), (84, 84), interpolation=cv2.INTER_AREA)

    def reset(self, seed: int) -> np.ndarray:
        obs, _ = self._env.reset(seed=int(seed))
        if self.provides_rgb:
            return self._ingest_rgb(obs, np.ones(self.num_envs, dtype=bool))
        return obs

    def step(self, actions: np.ndarray):
        obs, reward, terminated, truncated, info = self._env.step(np.asarray(actions, dtype=np.int64))
        if self.provides_rgb:
            done = np.logical_or(terminated, truncated)
            final = None
            if done.any():  # the ended episodes' last stack: older frames shifted, ALE's final frame added
                final = np.concatenate([self._stack[:, 1:], np.zeros_like(self._stack[:, :1])], 1)
                for i in np.flatnonzero(done):
                    final[i, -1] = self._gray84(info["final_obs"][i, 0])
            obs = self._ingest_rgb(obs, done)
            if final is not None:
                info = dict(info, final_obs=final)
        return obs, reward.astype(np.float32), terminated, truncated, info

    def rgb(self) -> np.ndarray:
        if not self.provides_rgb:
            raise RuntimeError("this env was built without RGB frames (with_rgb=False)")
        return self._rgb_hwc.transpose(0, 3, 1, 2)

    def close(self) -> None:
        self._env.close()
