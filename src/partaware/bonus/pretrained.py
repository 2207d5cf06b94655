"""The file ``partaware pretrain-idm`` writes and ``--bonus fixed-feature-rnd`` reads: a pretrained
attention IDM (Fig. 2 of the paper), checked on load against the run that uses it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..checkpoint import load_file, load_weights
from ..errors import CheckpointError
from ..fileio import write_bytes_atomic
from .attention import AttentionIDM

PRETRAINED_FORMAT = "partaware-pretrained-idm-1"


def save_pretrained(idm: AttentionIDM, path: Path, meta: dict[str, Any]) -> None:
    """Write the file atomically (a temporary name, then rename)."""
    import io

    buf = io.BytesIO()
    torch.save(
        {
            "format": PRETRAINED_FORMAT,
            "idm": idm.state_dict(),
            "input_kind": idm.input_kind,
            "num_actions": idm.num_actions,
            **meta,
        },
        buf,
    )
    write_bytes_atomic(path, buf.getvalue(), make_parents=True)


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
    load_weights(idm, state["idm"], path, "IDM")
    return state


def check_pretrained_file(path: str | Path, game: str, idm_input: str) -> None:
    """Refuse, in one line, a --fixed-encoder file that is not a pretrained IDM for this game and input."""
    from ..games import rom_id

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"--fixed-encoder {path}: no such file")
    state = load_file(path)
    if state.get("format") != PRETRAINED_FORMAT:
        raise CheckpointError(f"--fixed-encoder {path}: not a pretrained IDM (make one with `partaware pretrain-idm`)")
    if state.get("input_kind") != idm_input:
        raise CheckpointError(
            f"--fixed-encoder {path}: IDM for input {state.get('input_kind')}, this run has --idm-input {idm_input}"
        )
    if "game" in state and rom_id(str(state["game"])) != rom_id(game):
        raise CheckpointError(f"--fixed-encoder {path}: pretrained on {state['game']}, this run plays {game}")
