"""The package's house rules: the layer contracts hold, and the names users import keep working."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(
    shutil.which("lint-imports") is None, reason="import-linter is not installed (pip install -e '.[lint]')"
)
def test_import_contracts_hold():
    """The layers of pyproject.toml's [tool.importlinter] (also run by .ci/run on its own)."""
    out = subprocess.run(["lint-imports"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-3000:]
    assert "0 broken" in out.stdout


def test_public_names_and_a_user_bonus_through_the_registry():
    """The names users import, and a bonus registered in a script built by name (tests/test_plugins.py trains
    one end to end, from a plugin file, through the Python API and the CLI)."""
    from partaware.bonus.base import REGISTRY, Bonus
    from partaware.bonus.frames import FrameBonus
    from partaware.bonus.registry import available, make_bonus, register
    from partaware.config import TrainConfig, resolve

    assert resolve(TrainConfig()).bonus in available()  # the default bonus, as a run resolves it

    @register("test-constant")
    class ConstantBonus(Bonus):
        needs_input_stats = False

        def score(self, rollout):
            return torch.ones_like(rollout.ext_rewards)

    try:
        assert "test-constant" in available()
        bonus = make_bonus(TrainConfig(bonus="test-constant"), num_actions=3, device=torch.device("cpu"))
        assert isinstance(bonus, ConstantBonus) and bonus.name == "test-constant"
        # the studies' interface is optional: a trainer-only bonus does not offer it, RND does
        assert not isinstance(bonus, FrameBonus)
        assert isinstance(make_bonus(TrainConfig(bonus="rnd"), 3, torch.device("cpu")), FrameBonus)

        class AnotherBonus(ConstantBonus):
            pass

        with pytest.raises(ValueError, match="registered twice.*replace=True"):
            register("test-constant")(AnotherBonus)
        assert REGISTRY["test-constant"] is ConstantBonus
    finally:
        REGISTRY.pop("test-constant", None)
