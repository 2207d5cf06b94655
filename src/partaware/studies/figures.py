"""Figures: the attention map and code of a trained IDM (Fig. 7 a-c)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..bonus.attention import soft_code, top_n_code
from ..fileio import save_figure_atomic
from ..playback import load_agent
from .common.pictures import OVERLAY_OPACITY, attention_tint
from .common.rollout import agent_frames


def _matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def attention_figure(
    path: Path,
    out: Path,
    num_frames: int = 4,
    code_n: int | None = None,
    warmup: int = 60,
    seed: int = 0,
    device: str = "cpu",
) -> dict[str, Any]:
    """Play the checkpoint's agent, pick ``num_frames`` frames, and draw for each: the frame, the
    attention map alpha over it, and the code z (top-n cells). Returns what was drawn."""
    # refuses, in one line, a run whose bonus has no IDM and any Rainbow run (its checkpoint holds none)
    agent = load_agent(path, torch.device(device), idm=True)
    cfg, ckpt, idm = agent.cfg, agent.checkpoint, agent.idm
    n = code_n or cfg.code_n
    torch.manual_seed(seed)  # the agent's sampled actions
    with_rgb = True  # the figure shows RGB frames; every env here can render them
    frames = []
    for i, step in enumerate(
        agent_frames(agent, steps=warmup + num_frames * 15, num_envs=1, with_rgb=with_rgb, seed=seed)
    ):
        if i >= warmup and (i - warmup) % 15 == 0:
            frames.append((step["next_obs"][0], step["next_rgb"][0]))
    gray = torch.from_numpy(np.stack([f[0][-1:] for f in frames]))
    shown = [f[1].transpose(1, 2, 0) for f in frames]
    idm_in = torch.from_numpy(np.stack([f[1] for f in frames])) if cfg.idm_input == "rgb160" else gray
    with torch.no_grad():
        m = idm.attention_map(idm_in.to(agent.device)).float().cpu()
    alpha, z = soft_code(m), top_n_code(m, n)

    plt = _matplotlib()
    fig, axes = plt.subplots(3, len(frames), figsize=(2.6 * len(frames), 8), squeeze=False)
    for j, img in enumerate(shown):
        h, w = img.shape[:2]
        extent = (0, w, h, 0)
        cmap = None
        axes[0, j].imshow(img, cmap=cmap)
        axes[1, j].imshow(img, cmap=cmap)
        level = attention_tint(alpha[j].numpy())  # as the --overlay video tints it: a flat map tints nothing
        axes[1, j].imshow(
            level, cmap="jet", alpha=OVERLAY_OPACITY * level, vmin=0, vmax=1, extent=extent, interpolation="nearest"
        )
        axes[2, j].imshow(img, cmap=cmap)
        code = np.ma.masked_where(z[j].numpy() == 0, z[j].numpy())  # only the chosen cells are painted
        axes[2, j].imshow(code, cmap="autumn", alpha=0.6, extent=extent, interpolation="nearest", vmin=0, vmax=1)
        for i in range(3):
            axes[i, j].set_xticks([])
            axes[i, j].set_yticks([])
    for i, label in enumerate(["(a) frame", "(b) attention alpha", f"(c) code z, n={n}"]):
        axes[i, 0].set_ylabel(label)
    fig.suptitle(f"{cfg.game} - {cfg.bonus} - IDM {cfg.idm_input} - {ckpt.name}")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure_atomic(fig, out)
    plt.close(fig)
    return {"checkpoint": str(ckpt), "frames": len(frames), "code_n": n, "out": str(out)}
