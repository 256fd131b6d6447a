"""Projection-based Constrained Policy Optimization (Yang et al., 2020) on sb3-contrib's TRPO."""
from __future__ import annotations

import torch as th

from .trust_region import ConstrainedTrustRegion
from .trust_region_steps import check_metric, pcpo_step


class PCPO(ConstrainedTrustRegion):
    """Each update takes the TRPO step, then projects it onto the linearised cost constraint
    (:func:`~roscom_opt.algos.trust_region_steps.pcpo_step`).

    :param metric: ``"kl"`` projects in the Fisher metric, ``"l2"`` in the Euclidean one.
    Logs ``train/projected`` (1 when the projection moved the step).
    """

    def __init__(self, *args, metric: str = "kl", **kwargs):
        self.metric = check_metric(metric)
        super().__init__(*args, **kwargs)

    def _constrained_step(self, g: th.Tensor, b: th.Tensor, h_inv_g: th.Tensor, h_inv_b: th.Tensor,
                          constraint: float) -> tuple[th.Tensor, bool]:
        step = pcpo_step(g, b, h_inv_g, h_inv_b, constraint, self.target_kl, self.metric)
        self.logger.record("train/projected", float(step.projected))
        # A projected step trades reward for feasibility by design, so only the KL and cost are checked.
        return step.direction, False
