"""The rows, sizes and parameters of ``partaware stability``."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..common.params import StudyParams
from ..common.variants import Variant

#: the code sizes whose z the IDM views hold (the part-rnd rows)
CODE_NS = (1, 3, 5)
#: IDM inputs per no-grad pass when computing the views (as part_rnd's IDM_CHUNK on a CPU)
IDM_CHUNK = {"gray84": 256, "rgb160": 64}
#: at least this many probe states on each side of the frontier for its AUC
MIN_SIDE = 10
#: states of the first region whose frames and codes initialise the input statistics (the trainer's
#: random-agent phase)
STATS_INIT = 2048


# ------------------------------------------------------------------------------------- variants
def drift_key(variant: Variant) -> str | None:
    """The key of :func:`.measures.input_drift` that measures this variant's input (None: no input, or one
    the IDM does not make)."""
    if variant.view == "z":
        return f"z{variant.code_n}_rel"
    return {"alpha": "alpha_rel", "f": "f_rel"}.get(variant.view or "")


VARIANTS = (
    Variant("rnd", "rnd"),
    Variant("part-rnd n=1", "part-rnd", 1, "z"),
    Variant("part-rnd n=3", "part-rnd", 3, "z"),
    Variant("part-rnd n=5", "part-rnd", 5, "z"),
    Variant("soft-rnd", "soft-rnd", view="alpha"),
    Variant("feature-rnd", "feature-rnd", view="f"),
    Variant("oracle", "part-rnd", 1, "oracle"),
)


@dataclass
class Settings:
    """One experiment's sizes. ``QUICK`` is the <5 minute setting, ``FULL`` the documented one."""

    transitions: int
    held_out: int  # per side: familiar and novel probe states
    steps: int  # minibatches: one IDM step, then one step of every predictor
    idm_batch: int
    predictor_batch: int
    evals: int  # evaluation points after the start
    step_probe: int  # probe states whose inputs are compared after every IDM step
    idm_pretrain_steps: int  # IDM steps on the familiar region before the run (0: untrained at the start)
    seeds: tuple[int, ...]


QUICK = Settings(
    transitions=4_000,
    held_out=300,
    steps=120,
    idm_batch=32,
    predictor_batch=32,
    evals=5,
    step_probe=64,
    idm_pretrain_steps=400,
    seeds=(1, 2, 3),
)
FULL = Settings(
    transitions=16_000,
    held_out=1_000,
    steps=2_000,
    idm_batch=64,
    predictor_batch=64,
    evals=10,
    step_probe=128,
    idm_pretrain_steps=600,
    seeds=(1, 2, 3),
)


@dataclass(frozen=True, kw_only=True)
class StabilityParams(StudyParams):
    """Everything ``partaware stability`` is run with: the data source (:class:`StudyParams`), the sizes, the
    rows, and the two controls (``freeze_idm``: the IDM does not learn during the run, its drift is then
    exactly zero; ``freeze_predictors``: no predictor trains and the input statistics stay as initialised)."""

    settings: Settings = field(default_factory=lambda: FULL)
    variants: tuple[Variant, ...] = VARIANTS
    freeze_idm: bool = False
    freeze_predictors: bool = False
