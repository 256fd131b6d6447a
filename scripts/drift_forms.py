"""The acceleration level's drift term in three forms: the Jacobian of psi times (dq, dx), as the maps built
it until 2026-12-22; psi's forward directional derivative (``ca.jtimes``); and forward over forward mode on
the rows, ``jtimes(jtimes(e, v, dv), v, dv) + K_c jtimes(e, v, dv)``, as the maps build it now: instruction
counts and the largest difference from the first at the home pose with a random velocity
(docs/architecture.md item 15).

    python scripts/drift_forms.py [--systems kuka64,kuka100,7x35,arm7]

The systems are benchmarks/qp_anchor.py's. psi's slack-free part is the manifold's own ``viability_rows``
Function; the slack's part h(s) depends on neither q nor x, so it adds nothing to the drift.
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
    print("| system | rows | Jacobian x velocity: instructions | jtimes of psi | forward over forward | "
          "largest difference | scale |")
    print("|---|---|---|---|---|---|---|")
    for name in args.systems.split(","):
        m, q0 = build(name)
        cs = m.constraint_set
        q, x, p = cs.q, cs.x, cs.p
        r = ca.SX.sym("r", m.n_rows)
        dq, dx, K_c = ca.SX.sym("dq", m.nq), ca.SX.sym("dx", m.nx), ca.SX.sym("K_c")
        psi = m.functions["viability_rows"](q, x, p, r, dq, dx, K_c)
        v, dv = ca.vertcat(q, x), ca.vertcat(dq, dx)
        inputs = [q, x, p, r, dq, dx, K_c]
        jacobian = ca.Function("jacobian_form", inputs, [ca.jacobian(psi, v) @ dv])
        forward = ca.Function("jtimes_form", inputs, [ca.jtimes(psi, v, dv)])
        rates = ca.jtimes(m.functions["constraint_rows"](q, x, p, r), v, dv)
        rows_form = ca.Function("rows_form", inputs, [ca.jtimes(rates, v, dv) + K_c * rates])
        point = [q0, np.zeros(m.nx), np.zeros(m.np), np.zeros(m.n_rows),
                 np.random.default_rng(0).normal(size=m.nq), np.zeros(m.nx), 2.0]
        a, b, c = (np.array(f(*point)).ravel() for f in (jacobian, forward, rows_form))
        print(f"| {name} | {m.n_rows} | {jacobian.n_instructions()} | {forward.n_instructions()} | "
              f"{rows_form.n_instructions()} | {max(np.abs(a - b).max(), np.abs(a - c).max()):.1e} | "
              f"{np.abs(a).max():.2f} |")


if __name__ == "__main__":
    main()
