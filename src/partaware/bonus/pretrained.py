"""The file ``partaware pretrain-idm`` writes and ``--bonus fixed-feature-rnd`` reads: a pretrained
attention IDM (Fig. 2 of the paper), checked on load against the run that uses it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..checkpoint import load_file
from ..errors import CheckpointError
from .attention import AttentionIDM

PRETRAINED_FORMAT = "partaware-pretrained-idm-1"


def save_pretrained(idm: AttentionIDM, path: Path, meta: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": PRETRAINED_FORMAT,
            "idm": idm.state_dict(),
            "input_kind": idm.input_kind,
            "num_actions": idm.num_actions,
            **meta,
        },
        path,
    )


def load_pretrained_idm(idm: AttentionIDM, path: str | Path, num_actions: int) -> dict[str, Any]:
    """Load a ``pretrain-idm`` file into ``idm`` after checking it fits (weights_only load)."""
    state = load_file(Path(path))
    if state.get("format") != PRETRAINED_FORMAT:
        raise CheckpointError(f"{path}: not a pretrained IDM (make one with `partaware pretrain-idm`)")
    if state["input_kind"] != idm.input_kind or state["num_actions"] != num_actions:
        raise CheckpointError(
            f"{path}: IDM for input {state['input_kind']} with {state['num_actions']} actions, "
            f"this run needs {idm.input_kind} with {num_actions}"
        )
    idm.load_state_dict(state["idm"])
    return state
