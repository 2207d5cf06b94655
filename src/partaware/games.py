"""Game identity: every accepted spelling of a game maps to one canonical ROM id.

The environment layer (which ROM to load), the presets of Section V-E (dense or sparse) and the default
run directory all read a game's identity from here, so ``MontezumaRevenge``, ``ALE/MontezumaRevenge-v5``
and ``montezuma_revenge`` are the same game everywhere (issue 11: the sparse preset was lost for some
spellings because two modules normalised names differently).
"""

from __future__ import annotations

import re

from .errors import ConfigError

#: The paper's six games (Section V-A): short name -> ALE ROM id.
PAPER_GAMES = {
    "Seaquest": "seaquest",
    "Qbert": "qbert",
    "Zaxxon": "zaxxon",
    "Hero": "hero",
    "Solaris": "solaris",
    "MontezumaRevenge": "montezuma_revenge",
}
#: Section V-E: the sparse-reward games, by ROM id.
SPARSE_ROMS = frozenset({"solaris", "montezuma_revenge"})
SYNTHETIC_GAMES = ("SpriteMaze",)


def _camel_to_snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def rom_id(game: str) -> str:
    """The ALE ROM id a name stands for, without checking that the ROM exists: a short name
    (``Seaquest``), a gymnasium id (``ALE/Seaquest-v5``) or a ROM id (``seaquest``). Synthetic games
    keep their name."""
    if game in SYNTHETIC_GAMES:
        return game
    name = re.sub(r"-v\d+$", "", game.removeprefix("ALE/"))
    return PAPER_GAMES.get(name) or (name if name.islower() else _camel_to_snake(name))


def short_name(game: str) -> str:
    """A readable name for run directories and figures: the paper's short name where there is one."""
    rom = rom_id(game)
    for short, known in PAPER_GAMES.items():
        if known == rom:
            return short
    return re.sub(r"-v\d+$", "", game.removeprefix("ALE/"))


def is_sparse(game: str) -> bool:
    """Whether the paper's sparse-reward preset applies (Solaris, Montezuma's Revenge), any spelling."""
    return rom_id(game) in SPARSE_ROMS


def resolve_game(game: str) -> str:
    """The ROM id of an ALE game; raises :class:`ConfigError` naming the paper's games when that ROM
    does not ship with ale-py."""
    from ale_py import roms

    rom = rom_id(game)
    if rom not in roms.get_all_rom_ids():
        raise ConfigError(
            f"unknown game {game!r}: use one of {', '.join(PAPER_GAMES)}, SpriteMaze, or an ALE/<Name>-v5 id"
        )
    return rom


def check_game(game: str) -> None:
    """Validate a game name without building anything (before a run directory is created)."""
    if game not in SYNTHETIC_GAMES:
        resolve_game(game)
