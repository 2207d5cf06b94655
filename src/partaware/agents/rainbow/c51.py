"""The C51 pieces of Dopamine's Rainbow loss: the projection of Eq. 7 (Bellemare et al. 2017), the target built
from the target net, the per-sample cross-entropy and the prioritised-replay weights and priorities.

Line numbers are ``dopamine/agents/rainbow/rainbow_agent.py`` at D-2019 (977193d, Taiga's Dopamine), with
D-HEAD's ``dopamine/tf/agents/rainbow/rainbow_agent.py`` in brackets. Everything is vectorised over the batch.
"""

from __future__ import annotations

import numpy as np
import torch

# Added before a square root so neither the weights nor the priorities divide by or root a zero
# (:269 and :280 [:279, :290]).
SQRT_EPS = 1e-10


def project_distribution(supports: torch.Tensor, weights: torch.Tensor, target_support: torch.Tensor) -> torch.Tensor:
    """Project each row's distribution (atoms ``supports`` (B, K_src) with probabilities ``weights`` (B, K_src))
    onto the evenly spaced ``target_support`` (K,), returning (B, K) (``project_distribution`` :329 [:337]).

    Eq. 7: clip each source atom to [target_support[0], target_support[-1]], then target atom j receives
    sum_i w_i * clip(1 - |z_i - t_j| / dz, 0, 1). An atom on a target atom gives it all its mass; one in between
    splits linearly between its two neighbours, so each row keeps its total mass.
    """
    v_min, v_max = target_support[0], target_support[-1]
    delta_z = target_support[1] - target_support[0]
    clipped = supports.clamp(min=v_min, max=v_max)
    # (B, 1, K_src) against (1, K, 1): the share of every source atom going to every target atom.
    distance = (clipped[:, None, :] - target_support[None, :, None]).abs()
    share = (1.0 - distance / delta_z).clamp(0.0, 1.0)
    return (share * weights[:, None, :]).sum(dim=-1)


def target_distribution(
    target_logits_next: torch.Tensor,
    rewards: torch.Tensor,
    terminals: torch.Tensor,
    gamma_n: float,
    support: torch.Tensor,
) -> torch.Tensor:
    """The projected target (B, K) for n-step returns ``rewards`` (B,) and the target net's logits on the next
    states (B, A, K) (``_build_target_distribution`` :190-240 [:195-250]).

    The atoms are r + gamma_n * (1 - terminal) * z (:219-225). The bootstrap action is the **target** net's own
    argmax, and its probabilities come from the same net: Dopamine's Rainbow has no double Q (:227-238). The
    result carries no gradient (``tf.stop_gradient`` :249 [:258]).
    """
    with torch.no_grad():
        probabilities = torch.softmax(target_logits_next.float(), dim=-1)
        q_next = (probabilities * support).sum(dim=-1)
        # torch.argmax, like tf.argmax, returns the first of tied maxima.
        best = q_next.argmax(dim=1)
        rows = torch.arange(probabilities.shape[0], device=probabilities.device)
        next_probabilities = probabilities[rows, best]
        bootstrap = gamma_n * (1.0 - terminals.to(probabilities.dtype))
        atoms = rewards.to(probabilities.dtype)[:, None] + bootstrap[:, None] * support[None, :]
        return project_distribution(atoms, next_probabilities, support)


def cross_entropy(online_logits: torch.Tensor, actions: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-sample -sum_j target_j * log softmax(logits of the taken action)_j, shape (B,)
    (``softmax_cross_entropy_with_logits`` :259 [:269]). Unweighted: the priorities come from this."""
    rows = torch.arange(online_logits.shape[0], device=online_logits.device)
    chosen = online_logits[rows, actions.long()].float()
    return -(target * torch.log_softmax(chosen, dim=-1)).sum(dim=-1)


def importance_weights(probabilities: torch.Tensor | np.ndarray) -> torch.Tensor:
    """1 / sqrt(p + 1e-10) divided by the batch max (:269-270 [:279-280]), where p is the raw priority stored in
    the sum tree (not divided by the total, which cancels under the max). Beta is fixed at 0.5 (the square root);
    there is no annealing and no N factor."""
    weights = 1.0 / torch.sqrt(torch.as_tensor(probabilities) + SQRT_EPS)
    return weights / weights.max()


def priorities(ce: torch.Tensor) -> torch.Tensor:
    """The priority written back for every sampled index: sqrt(CE + 1e-10) from the unweighted per-sample CE
    (:279-280 [:289-290]). Sampling is proportional to it, so Schaul's alpha = 0.5 applies to the CE."""
    return torch.sqrt(ce.detach() + SQRT_EPS)
