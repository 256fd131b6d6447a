"""The tracking margin: the plant's one-step error, estimated online and budgeted like noise."""
from pathlib import Path

import numpy as np
import pytest

from roscom_opt import risk
from roscom_opt.errors import InvalidParameterError
from roscom_opt.system_file import load_system
from roscom_opt.tracking import TrackingMargin
from roscom_opt.verify import verify_system

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "three_link_arm.py"
SHAKY = "\ndef plant(q, dq, u, dt, rng):\n    return q + dt * u + rng.normal(0.0, 2e-3, q.size), u\n"


def test_innovations_give_the_margin_of_the_summed_noise():
    m = load_system(EXAMPLE).manifold
    tracker = TrackingMargin(m, min_samples=30)
    rng = np.random.default_rng(0)
    rows = tracker.rows
    for _ in range(29):
        tracker.update(rng.normal(0.001, 0.004, m.n_rows), np.zeros(m.n_rows))
    assert not tracker.margin.any()  # too few samples to trust yet
    for _ in range(5000):
        tracker.update(rng.normal(0.001, 0.004, m.n_rows), np.zeros(m.n_rows))
    wall = list(m.row_labels()).index("wall")
    kappa = float(risk.kappa(0.99, "cvar"))
    expected = 0.001 + kappa * (np.sqrt(0.02 ** 2 + 0.004 ** 2) - 0.02)
    assert tracker.margin[wall] == pytest.approx(expected, rel=0.1)
    joint0 = list(m.row_labels()).index("joint0")  # deterministic: the whole error is budgeted
    assert tracker.margin[joint0] == pytest.approx(0.001 + kappa * 0.004, rel=0.1)
    assert set(np.flatnonzero(tracker.margin)) <= set(rows)


def test_an_exact_plant_gets_no_margin():
    system = load_system(EXAMPLE)
    layer = system.layer()
    q = system.q0.copy()
    layer.reset(q)
    rng = np.random.default_rng(1)
    for _ in range(500):
        q = q + system.dt * layer.command(rng.uniform(-1, 1, layer.action_dim), q)
    assert layer.tracking.samples == 499
    assert layer.tracking.margin.max() < 1e-12


def test_a_shaky_plant_is_budgeted_and_the_promise_kept(tmp_path):
    """2 mm of joint noise per step: without the margin the rows ridden at their bounds cross them."""
    path = tmp_path / "shaky_arm.py"
    path.write_text(EXAMPLE.read_text() + SHAKY)
    system = load_system(path)
    off = {r.name: r for r in verify_system(system, "boundary", 4000, seed=0, tracking_margin=False)}
    on = {r.name: r for r in verify_system(system, "boundary", 4000, seed=0)}
    assert off["joint0"].nominal_violations > 0.02 * 4000  # the deterministic row, crossed by the plant alone
    assert on["joint0"].nominal_violations < 0.01 * 4000
    assert all(r.upper_95 <= r.promised for r in on.values())  # the statistical promise holds
    # a row whose noise-free value the unmodelled shake still pushed past its bound is not kept, loudly
    assert all(r.kept == (r.worst_nominal_excess <= 1e-6) for r in on.values())


def test_tracking_needs_the_discrete_map():
    system = load_system(EXAMPLE)
    with pytest.raises(Exception, match="tracking_margin needs discretisation='discrete'"):
        system.layer(discretisation="euler", tracking_margin=True)
    assert system.layer(discretisation="euler").tracking is None
    with pytest.raises(InvalidParameterError, match="min_samples"):
        TrackingMargin(system.manifold, min_samples=1)
