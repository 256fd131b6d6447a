"""Discrete-time consistency: the command that keeps the promise at the samples, not only in continuous time.

The null-space maps hold ``dc/dt = -K_c c`` (velocity level) or the ``K_c``/``K_v``
viability cascade (acceleration level) in continuous time. A controller samples:
it applies ``u`` for ``dt`` and the state jumps along a curved manifold, so the
rows drift by the robot's curvature, the square slack's own curvature
``dt^2 ds^2 / 2`` and the motion of ``x``, and error correction removes only
the fraction ``K_c dt`` of that per step (``docs/math.md``, "Discrete-time
invariance").

Here the map is made consistent with the exact plant:

- **Sampled targets.** Velocity level, on every row of ``c(q, s)``:
  ``c(z + dt u) = (1 - K_c dt) c(z)``, except that a slack row found outside its bound
  (a plant error or a binding box put it there) is brought back within the step.
  Acceleration level, with the ZOH double integrator and ``e`` the slack-free rows:
  the sampled viability of the step
  ``psi_k = (e(q_{k+1}) - (1 - K_c dt) e(q_k)) / dt + h(s_k) + dt/2 h'(s_k) ds_k`` follows
  ``psi_k = (1 - K_v dt) psi_{k-1}``, the Euler discretisation of the cascade.
  Both imply the inequalities at every sample, because ``h >= 0``: at the
  velocity level ``g(q+) - b = (1 - K_c dt) c - h(s+)``, at the acceleration
  level ``e_{k+1} = (1 - K_c dt) e_k + dt (psi_k - h) <= (1 - K_c dt) e_k`` once
  ``psi <= 0``.
- **Newton and chord iterations** reach the target: each predicts the next sample
  with the current command and subtracts ``J^+ r`` (scaled by the step's
  sensitivity), with ``J`` factorised once at the Euler command's predicted state.
  The correction lies in the row space of ``J``, so the tangent (action) part of
  the command is left as it was, up to the turn of ``J`` within one step.
- **The box** is honoured by shrinking the action's share after each correction,
  never the correction; what the box still forbids is reported as the predicted
  excess, not hidden. At the acceleration level the joint velocity limits are rows
  of their own (:class:`VelocityRows`): a joint the box holds is taken out of the
  correction and the other joints meet the rows' targets.
- **One-sided slack synchronisation** (velocity level): where the slack claims more
  room than the measured state has (``g - b + h(s) > 0``, after a plant error or a
  binding box), it is reset to the room there is; elsewhere the slack keeps its
  own dynamics, so that a row at its bound can still leave it (a slack forced to
  zero there would pin the state to the bound).
"""
from __future__ import annotations

from typing import Callable

import casadi as ca

from .tangent import DampedPseudoInverse, box_share_sym

DISCRETISATIONS = ("discrete", "euler")
# One Newton step, then chord steps. On the air-hockey arm under the exact plant (dt 0.02, the
# worst-case policy: `roscom verify --constraints examples/air_hockey_arm.py --policy boundary
# --steps 20000`, its "nominal" columns), three iterations left noise-free rows up to 3.4e-6 past
# their bounds on 18 steps, five leave 2.4e-8 on 3; each iteration adds about 3% to the 7-joint
# arm's map (the instruction counts that benchmarks/layer_latency.py prints).
CHORD_ITERATIONS = 5


def chord_command(correction, tangent, beta, residual: Callable, jacobian: Callable, pinv: DampedPseudoInverse,
                  sensitivity, nq: int, lo, hi, iterations: int = CHORD_ITERATIONS, box_share=box_share_sym,
                  velocity_rows: "VelocityRows | None" = None):
    """The command ``w + beta * tangent`` after iterations that drive ``residual`` to zero, before its clip.

    ``residual(u)`` is the sampled target's residual of the command ``u``, and
    ``sensitivity * jacobian(u)`` its derivative in ``u``. The derivative is
    factorised once, at the Euler command's predicted state (a Newton step; the
    current state's factor converges badly where a slack changes sign within the
    step), and reused by the later iterations (chord steps), with the damping of
    ``pinv``. The caller clips the joint part into ``[lo, hi]``, which is exact
    whenever the box left room; with ``velocity_rows`` the joints the box holds are
    first taken out of the correction (:class:`VelocityRows`). SX or MX alike: ``pinv`` and ``box_share`` are of the manifold's form.
    """
    w = correction
    step = pinv.at(jacobian(w + beta * tangent))
    for _ in range(iterations):
        w = w - step.apply(residual(w + beta * tangent)) / sensitivity
        beta = ca.fmin(beta, box_share(w[:nq], tangent[:nq], lo, hi))
    u = w + beta * tangent
    if velocity_rows is None:
        return u
    return velocity_rows.hold(u, residual, step, sensitivity, nq, lo, hi)


class VelocityRows:
    """Each joint's limit ``|dq_i| <= v_max`` as a first-order row of the acceleration-level step.

    The row ``w_i = |dq_i| - v_max`` has relative degree one in the acceleration. Its sampled
    viability is the one ``psi`` has: ``w_{k+1} <= (1 - K_v dt) w_k`` (deadbeat where ``K_v dt >= 1``),
    so a joint approaches its limit geometrically instead of hitting it; with the acceleration limit
    that is the box ``[lo, hi]``. Where the command leaves the box, the joint is held on its bound and
    the constraint rows' sampled targets are met by the others: ``PASSES`` chord steps on the rows'
    Jacobian with the held joints' columns removed, minimum-norm in the free joints and the slack
    rates (an active set; a joint joins it where it reaches its bound, so the command is continuous
    there). Where both are feasible both hold. A pass that finds no joint outside the box is one more
    chord step: its Jacobian is the chord's, so it reuses the chord's factor instead of factoring again
    (``refactored``); the passes then cost a factorisation only where a joint is held.

    Where they conflict (the free columns lose rank, or need more than the acceleration limit), the
    velocity rows keep priority and the constraint rows get the damped least-squares compromise,
    reported as ``predicted_excess``. The other order (a last chord step on the full Jacobian that
    gives the held joints what the free ones could not) let the joints of ``scripts/velocity_rows.py``'s
    arm run to 8.8 rad/s against 2 and its line drift 3 cm: a command past the velocity limit, which
    a drive does not execute anyway, carried the arm into worse conflicts (``docs/architecture.md``, item 9).
    """

    PASSES = 3

    def __init__(self, rank_tol: float):
        self._rank_tol = rank_tol

    def hold(self, u, residual: Callable, chord: DampedPseudoInverse, sensitivity, nq: int, lo, hi):
        """``u`` with its joints held in ``[lo, hi]`` where the rows allow; ``chord`` the chord's factorised
        pseudo-inverse (of the manifold's form), whose Jacobian the passes mask.

        Where the free columns come close to losing rank without reaching the damping's threshold, the
        passes can amplify the residual into huge (or non-finite) commands; the held command is then
        kept only if its clipped residual is no larger than the plain clip's, else the plain clip stands.
        """
        def clipped(v):
            return ca.vertcat(ca.fmin(ca.fmax(v[:nq], lo), hi), v[nq:])

        start = u
        J = chord.J
        J_q = J[:, :nq]
        for _ in range(self.PASSES):
            a = u[:nq]
            held = ca.fmin(ca.fmax(a, lo), hi) - a  # zero on the free joints
            free = held == 0
            J_free = ca.horzcat(J_q @ ca.diag(free), J[:, nq:])
            masked = chord.refactored(J_free, self._rank_tol, ca.mmax(ca.fabs(held)) > 0)
            move = -masked.apply(residual(u) / sensitivity + J_q @ held)
            u = u + ca.vertcat(held, type(u).zeros(u.numel() - nq)) + move  # move is 0 on held joints
        better = ca.mmax(ca.fabs(residual(clipped(u)))) <= ca.mmax(ca.fabs(residual(clipped(start))))
        # A NaN compares False: the plain clip. Both sides are computed already, so the select is element-wise:
        # a short-circuit switch would make each side a Function of the map's inputs and compute it again.
        return ca.if_else(better, u, start)


def on_rows(values, elsewhere, rows: list[int]):
    """``values`` on the listed rows and ``elsewhere`` on the others (SX or MX, vectors of one length)."""
    out = type(elsewhere)(elsewhere)
    if rows:
        out[rows] = values[rows]
    return out


def synchronised_slack(s, slack_free, slack):
    """Slack that claims no more room than the state has: ``h(s) <= max(-slack_free, 0)``, same sign."""
    if not s.numel():
        return s
    room = ca.fmax(-slack_free, 0.0)
    claims_more = slack_free + slack.h(s) > 0
    sign = 1.0 - 2.0 * (s < 0)
    return ca.if_else(claims_more, sign * slack.inverse_sym(room), s)


def row_excess(slack_free_next, allowed, equality_residual, slack_rows: list[int]):
    """The largest predicted miss: an inequality row above what it may reach, or an equality off target."""
    miss = on_rows(slack_free_next - allowed, ca.fabs(equality_residual), slack_rows)
    return ca.fmax(0.0, ca.mmax(miss))
