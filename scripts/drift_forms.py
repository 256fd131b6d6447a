"""The acceleration level's drift term in two forms: the Jacobian of psi times (dq, dx), as the maps build
it, against its forward directional derivative (``ca.jtimes``): instruction counts and the largest difference
at the home pose with a random velocity (docs/architecture.md item 15).

    python scripts/drift_forms.py [--systems kuka64,kuka100,7x35,arm7]

The systems are benchmarks/qp_anchor.py's. psi is rebuilt here as ConstraintManifold._build_rows builds it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from qp_anchor import build  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", default="kuka64,kuka100,7x35,arm7")
    args = parser.parse_args()
    print("| system | rows | Jacobian x velocity: instructions | jtimes: instructions | largest difference | scale |")
    print("|---|---|---|---|---|---|")
    for name in args.systems.split(","):
        m, q0 = build(name)
        cs = m.constraint_set
        q, x, p = cs.q, cs.x, cs.p
        s, r = ca.SX.sym("s", m.n_slack), ca.SX.sym("r", m.n_rows)
        exprs = ca.vertcat(*[c.expr for c in cs])
        index = {n: i for i, n in enumerate(cs.names)}
        g = ca.vertcat(*[row.sign * exprs[index[row.constraint]] for row in m.rows]) - r
        c = g + m._h_rows(s)
        J_z, J_x = ca.jacobian(c, ca.vertcat(q, s)), ca.jacobian(c, x)
        dq, dx, K_c = ca.SX.sym("dq", m.nq), ca.SX.sym("dx", m.nx), ca.SX.sym("K_c")
        psi = J_z[:, :m.nq] @ dq + J_x @ dx + K_c * g + m._h_rows(s)
        v, dv = ca.vertcat(q, x), ca.vertcat(dq, dx)
        inputs = [q, s, x, p, r, dq, dx, K_c]
        jacobian = ca.Function("jacobian_form", inputs, [ca.jacobian(psi, v) @ dv])
        forward = ca.Function("jtimes_form", inputs, [ca.jtimes(psi, v, dv)])
        point = [q0, np.zeros(m.n_slack), np.zeros(m.nx), np.zeros(m.np), np.zeros(m.n_rows),
                 np.random.default_rng(0).normal(size=m.nq), np.zeros(m.nx), 2.0]
        a, b = (np.array(f(*point)).ravel() for f in (jacobian, forward))
        print(f"| {name} | {m.n_rows} | {jacobian.n_instructions()} | {forward.n_instructions()} | "
              f"{np.abs(a - b).max():.1e} | {np.abs(a).max():.2f} |")


if __name__ == "__main__":
    main()
