"""The paper's method and its ablations: RND whose target and predictor also see an output of the
attention IDM of s_{t+1} (:mod:`.idm_input` computes it, :mod:`.rnd` fuses it with the frame).

- ``part-rnd`` (Eq. 13-14): the binary code z_{t+1} = top-n cells of the attention map m_{t+1}.
- ``soft-rnd`` (Fig. 7d): the soft map alpha_{t+1} = softmax(m_{t+1}) instead of z.
- ``feature-rnd`` (Fig. 8): the learnable encoder features f_{t+1} themselves.
- ``fixed-feature-rnd`` (Fig. 2): f_{t+1} from an encoder pretrained on a trained agent's data and
  then frozen (``partaware pretrain-idm`` makes it).

Algorithm 1's order holds: ``score`` computes z_{t+1} with the IDM as it was during the rollout and
stores it; the predictor trains on that stored code; the IDM trains on the same minibatch after the
predictor (and after the PPO step).
"""

from __future__ import annotations

from .base import register
from .idm_input import IDMFeatures, PretrainedFeatures, SoftMap, TopNCode
from .rnd import RNDBonus


@register("part-rnd")
class PartRNDBonus(RNDBonus):
    """The paper's method: z = top-n cells of the attention map of s_{t+1} (Eq. 13), b = Eq. 14."""

    source = TopNCode


@register("soft-rnd")
class SoftRNDBonus(RNDBonus):
    """Ablation (Fig. 7d): the soft attention alpha = softmax(m) enters RND where z would."""

    source = SoftMap


@register("feature-rnd")
class FeatureRNDBonus(RNDBonus):
    """Ablation (Fig. 8): the learnable IDM features f_{t+1} (C, 7, 7) enter RND, whitened and joined
    to the conv features; the paper reports this hurts because f keeps moving."""

    source = IDMFeatures


@register("fixed-feature-rnd")
class FixedFeatureRNDBonus(RNDBonus):
    """Ablation (Fig. 2): features of an IDM pretrained on a trained agent's transitions, frozen
    (``--fixed-encoder``; a resumed run takes the encoder from its checkpoint)."""

    source = PretrainedFeatures
