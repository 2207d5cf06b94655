"""Game identity: every accepted spelling of a game maps to one canonical name.

A game is one of three kinds, told apart by its name alone (nothing is built or imported here except
ale-py's ROM list):

- an ALE game, in any spelling the ALE has: a short name (``Seaquest``, ``MsPacman``), its ROM id
  (``ms_pacman``), lower case or with dashes (``mspacman``, ``ms-pacman``), or the gymnasium id
  (``ALE/MsPacman-v5``); its canonical name is the ROM id;
- a synthetic game of this package (``SpriteMaze``, also ``spritemaze`` or its gymnasium id
  ``partaware/SpriteMaze-v0``); its canonical name is the one in :data:`SYNTHETIC_GAMES`;
- a user's environment: a gymnasium id (``CartPole-v1``, ``MiniGrid-Empty-5x5-v0``, ``ns/Name-v0``) or a
  ``module:factory`` spec; its canonical name is the spelling given (it names the user's code).

The environment layer (which env to build), the presets of Section V-E (dense or sparse) and the default
run directory all read a game's identity from here, so that ``MontezumaRevenge``,
``ALE/MontezumaRevenge-v5`` and ``montezuma_revenge`` are the same game everywhere (the sparse preset
was once lost for some spellings because two modules normalised names differently).
"""

from __future__ import annotations

import difflib
import functools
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
#: This package's synthetic games (built by ``partaware.envs``; the env registry has one entry for each).
SYNTHETIC_GAMES = ("SpriteMaze",)
#: Gymnasium ids this package registers for its synthetic games: id -> canonical name.
SYNTHETIC_GYM_IDS = {"partaware/SpriteMaze-v0": "SpriteMaze"}

GAME_KINDS = ("ale", "synthetic", "user")
_VERSION = re.compile(r"-v\d+$")


def _key(name: str) -> str:
    """A spelling with case, underscores, dashes and spaces removed: ``ms_pacman`` -> ``mspacman``."""
    return re.sub(r"[^a-z0-9]", "", name.lower())


@functools.cache
def _roms_by_key() -> dict[str, str]:
    from ale_py import roms

    return {_key(rom): rom for rom in roms.get_all_rom_ids()}


def _paper_rom(key: str) -> str | None:
    """The paper's games are found without importing ale-py (config.resolve asks for every run)."""
    return next((rom for rom in PAPER_GAMES.values() if _key(rom) == key), None)


def is_user_env(game: str) -> bool:
    """Whether a name stands for a user's environment (a ``module:factory`` spec or a gymnasium id outside the
    ``ALE`` namespace), by its form alone: ``canonical`` keeps such names as they are."""
    if ":" in game:
        return True
    if game in SYNTHETIC_GYM_IDS:
        return False
    namespace, _, _name = game.rpartition("/")
    return namespace not in ("", "ALE")


def _unknown(game: str) -> ConfigError:
    roms = _roms_by_key()
    close = difflib.get_close_matches(_key(game), list(roms), n=3, cutoff=0.75)
    hint = f" (did you mean {', '.join(roms[key] for key in close)}?)" if close else ""
    return ConfigError(
        f"unknown game {game!r}{hint}: use one of {', '.join(PAPER_GAMES)}, SpriteMaze, any ALE game "
        "(MsPacman, ALE/MsPacman-v5, ms_pacman), a gymnasium id, or a module:factory spec"
    )


def canonical(game: str) -> str:
    """The one name of a game: the ROM id of an ALE game (``mspacman``, ``MsPacman``, ``ms-pacman`` and
    ``ALE/MsPacman-v5`` all give ``ms_pacman``), the canonical name of a synthetic game (``spritemaze`` and
    ``partaware/SpriteMaze-v0`` give ``SpriteMaze``), and a user's env spec as given. Raises
    :class:`ConfigError` (with the closest ROM names) for a bare name no kind claims."""
    if not isinstance(game, str) or not game.strip():
        raise ConfigError(f"a game name must be a non-empty string, got {game!r}")
    if game in SYNTHETIC_GYM_IDS:
        return SYNTHETIC_GYM_IDS[game]
    if is_user_env(game):
        return game
    namespace, _, name = game.rpartition("/")
    key = _key(_VERSION.sub("", name))
    if not namespace:
        synthetic = next((s for s in SYNTHETIC_GAMES if _key(s) == key), None)
        if synthetic is not None:
            return synthetic
    rom = _paper_rom(key) or _roms_by_key().get(key)
    if rom is not None:
        return rom
    if not namespace and _VERSION.search(name):
        return game  # a gymnasium id of the default namespace (CartPole-v1)
    raise _unknown(game)


def kind(game: str) -> str:
    """Which of :data:`GAME_KINDS` a game is (raises :class:`ConfigError` like :func:`canonical`)."""
    name = canonical(game)
    if name in SYNTHETIC_GAMES:
        return "synthetic"
    return "user" if _is_user_name(name) else "ale"


def _is_user_name(name: str) -> bool:
    """Of canonical names: a ROM id has no namespace, colon or version suffix; a user's env has one."""
    return is_user_env(name) or bool(_VERSION.search(name))


def _canonical_or_none(game: str) -> str | None:
    try:
        return canonical(game)
    except ConfigError:
        return None


def rom_id(game: str) -> str:
    """The canonical name of a game (the ROM id for an ALE game), for comparing two spellings; an unknown
    bare name is returned as it is (callers that must refuse it call :func:`check_game`)."""
    return _canonical_or_none(game) or game


def short_name(game: str) -> str:
    """A readable name for run directories and figures: the paper's short name where there is one, the
    ALE's PascalCase name for other ALE games (``MsPacman``), the synthetic game's name, and for a user's env
    its spec with path separators replaced (``mymod:make`` -> ``mymod-make``, ``ns/Name-v0`` -> ``Name``)."""
    name = _canonical_or_none(game)
    if name is None:
        return re.sub(r"[^A-Za-z0-9_.-]+", "-", _VERSION.sub("", game.removeprefix("ALE/")))
    for short, known in PAPER_GAMES.items():
        if known == name:
            return short
    if name in SYNTHETIC_GAMES:
        return name
    if not _is_user_name(name):
        return name.title().replace("_", "")  # ale_py.registration.rom_id_to_name
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", _VERSION.sub("", name.rpartition("/")[2]))


def is_sparse(game: str) -> bool:
    """Whether the paper's sparse-reward preset applies (Solaris, Montezuma's Revenge), any spelling."""
    return rom_id(game) in SPARSE_ROMS


def resolve_game(game: str) -> str:
    """The ROM id of an ALE game; raises :class:`ConfigError` naming the paper's games when the name is no
    ALE game (ale-py ships every ROM it knows)."""
    if kind(game) != "ale":
        raise ConfigError(
            f"{game!r} is not an ALE game: use one of {', '.join(PAPER_GAMES)}, or any ALE game (MsPacman, "
            "ALE/MsPacman-v5, ms_pacman)"
        )
    return canonical(game)


def check_game(game: str) -> None:
    """Validate a game name without building anything (before a run directory is created). A user's env
    is only checked for its form here; ``partaware.envs.check_env`` imports and checks it."""
    canonical(game)
