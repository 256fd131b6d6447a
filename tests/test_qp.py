"""The projection QP against a high-accuracy reference, for OSQP and every installed qpsolvers backend."""
import numpy as np
import pytest
import qpsolvers

from roscom_opt.errors import InvalidParameterError
from roscom_opt.qp import ProjectionQP, kkt_residual

BACKENDS = ["osqp"] + [s for s in ("daqp", "quadprog") if s in qpsolvers.available_solvers]


def _problem(rng, n=7, n_eq=1, n_in=8):
    A_eq, A_in = rng.normal(size=(n_eq, n)), rng.normal(size=(n_in, n))
    u_ref = rng.normal(0, 2.0, n)
    feasible = rng.uniform(-1.0, 1.0, n)  # makes the problem feasible by construction
    b_eq = A_eq @ feasible
    b_in = A_in @ feasible + rng.uniform(0.0, 0.5, n_in)
    lo, hi = -np.full(n, 1.5), np.full(n, 1.5)
    return u_ref, A_eq, b_eq, A_in, b_in, lo, hi


@pytest.mark.parametrize("solver", BACKENDS)
def test_projection_is_feasible_and_optimal(solver):
    rng = np.random.default_rng(0)
    qp = ProjectionQP(7, 1, 8, solver=solver)
    for _ in range(30):
        data = _problem(rng)
        res = qp.solve(*data)
        assert res.success, res.status
        assert res.residual <= 1e-8  # primal feasibility
        assert kkt_residual(res.u, *data) <= 1e-6


def test_backends_agree():
    rng = np.random.default_rng(1)
    solvers = {name: ProjectionQP(7, 1, 8, solver=name) for name in BACKENDS}
    for _ in range(20):
        data = _problem(rng)
        answers = [qp.solve(*data).u.copy() for qp in solvers.values()]
        for other in answers[1:]:
            np.testing.assert_allclose(other, answers[0], atol=1e-6)


def test_feasible_reference_is_returned_without_solving():
    qp = ProjectionQP(2, 0, 1)
    res = qp.solve(np.array([0.1, 0.2]), np.zeros((0, 2)), np.zeros(0), np.array([[1.0, 0.0]]), np.array([1.0]),
                   -np.ones(2), np.ones(2))
    assert res.success and res.status == "reference feasible"
    np.testing.assert_array_equal(res.u, [0.1, 0.2])


def test_infeasible_problem_is_reported_not_solved():
    qp = ProjectionQP(2, 1, 0)
    res = qp.solve(np.zeros(2), np.array([[1.0, 0.0]]), np.array([5.0]), np.zeros((0, 2)), np.zeros(0),
                   -np.ones(2), np.ones(2))
    assert not res.success and "infeasible" in res.status


def test_unknown_backend_and_bad_tolerance():
    with pytest.raises(InvalidParameterError, match="not installed"):
        ProjectionQP(2, 0, 1, solver="no-such-solver")
    with pytest.raises(InvalidParameterError, match="tolerance"):
        ProjectionQP(2, 0, 1, tolerance=0.0)
