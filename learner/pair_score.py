"""The pairwise receiver score (``train.pair_score``, an extension, off in the paper's setting).

The bilinear target logits of ``learner.networks.HybridActor`` score a receiver ``j`` for a
sender ``i`` as ``q_i . k_j``. The message rule the clones copy (``dp_sends_all``) sends where
``lose_i + gain_j(head_i) - cost_ij`` is largest, and that gain is a nonlinear function of the
sender's head task and the receiver's speed, load and queue length together. The pair score adds
a small MLP of the pair to every target logit:

    w_o . relu(W_h h_i + W_x [speed_j, load_j, queue_j, cost_ij, own group, self] + b)

with the receiver's numbers from the sender's mate rows in its own group and from the reports
closing the leaders' messages elsewhere (so it needs ``train.report_message``). The numpy actor
(``learner.runtime.actor``) computes the same (``pair_inputs`` below has a numpy twin there).
"""

from __future__ import annotations

import torch

from sim.obs import GroupField, MateField

PAIR_HIDDEN = 32
PAIR_INPUTS = 6  # speed, load, queue length, cost, own group, self
PAIR_FIELDS = (MateField.SPEED, MateField.LOAD, MateField.QUEUE_LENGTH)


def pair_inputs(
    p: dict[str, torch.Tensor], reports: torch.Tensor, is_own: torch.Tensor
) -> torch.Tensor:
    """``[..., N, M, G, 6]`` the receiver side of every (sender, group, slot) pair: the mate rows
    in the own group, ``reports [..., M, G, 3]`` (speed, load, queue length) elsewhere."""
    mates = p["mates"]  # [..., N, G, MATE_FIELDS]
    own = is_own[..., None, None]  # [..., N, M, 1, 1]
    mine = mates[..., None, :, list(PAIR_FIELDS)]  # [..., N, 1, G, 3]
    fields = torch.where(own, mine, reports[..., None, :, :, :])  # [..., N, M, G, 3]
    intra = mates[..., None, :, MateField.INTRA_COST]  # [..., N, 1, G]
    inter = p["groups"][..., GroupField.COST, None]  # [..., N, M, 1]
    cost = torch.where(is_own[..., None], intra, inter)
    flag = is_own[..., None].to(fields.dtype).expand_as(cost)
    me = mates[..., None, :, MateField.IS_SELF] * flag
    return torch.cat([fields, cost[..., None], flag[..., None], me[..., None]], dim=-1)


def pair_scores(
    h: torch.Tensor,
    x: torch.Tensor,
    w_h: torch.nn.Linear,
    w_x: torch.nn.Linear,
    w_o: torch.nn.Linear,
) -> torch.Tensor:
    """``[..., N, M, G]`` = ``w_o . relu(W_h h + W_x x)`` for ``h [..., N, H]``, ``x [..., N, M,
    G, 6]``."""
    z = torch.relu(w_h(h)[..., None, None, :] + w_x(x))
    return w_o(z)[..., 0]
