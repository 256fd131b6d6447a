"""Constrained Policy Optimization (Achiam et al., 2017) on sb3-contrib's TRPO."""
from __future__ import annotations

import torch as th

from .trust_region import ConstrainedTrustRegion
from .trust_region_steps import CPOCase, cpo_step

# Achiam's reference code asks the line search for a reward improvement only while the
# linearised problem has the current policy feasible; a recovery step may lose reward.
_REWARD_CHECKED = (CPOCase.ACTIVE, CPOCase.INACTIVE)


class CPO(ConstrainedTrustRegion):
    """Each update solves the trust-region problem with the linearised cost constraint in closed form
    (:func:`~roscom_opt.algos.trust_region_steps.cpo_step`): plain TRPO step while the constraint is
    inactive, the dual solution while it binds, the recovery step along ``-H^-1 b`` when no policy in
    the trust region is feasible. Logs ``train/cpo_case`` (:class:`CPOCase`), ``train/lagrange_multiplier``
    and ``train/nu``.
    """

    def _constrained_step(self, g: th.Tensor, b: th.Tensor, h_inv_g: th.Tensor, h_inv_b: th.Tensor,
                          constraint: float) -> tuple[th.Tensor, bool]:
        step = cpo_step(g, b, h_inv_g, h_inv_b, constraint, self.target_kl)
        self.logger.record("train/cpo_case", int(step.case))
        self.logger.record("train/lagrange_multiplier", step.lagrange_multiplier)
        self.logger.record("train/nu", step.nu)
        return step.direction, step.case in _REWARD_CHECKED
