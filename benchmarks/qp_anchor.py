"""The safety layer's step against a QP safety filter on the same tightened rows and the same states.

The anchor is what a controls engineer would otherwise run: ``min |u - u_ref|^2`` subject to the
tightened rows linearised at the state, ``J_q u <= -K_c (g - b)`` on inequality rows,
``J_q u = -K_c (f - target)`` on equality rows, and the velocity box, solved by a persistent
DAQP workspace (``daqp.Model``: update, then solve), ProxQP (``proxsuite.proxqp.dense``, warm
start) and OSQP (``osqp.OSQP``, warm start), at 1e-9 tolerances. Every step, one call each in turn
(interleaved, so a burst of load hits all alike): the default compiled ``SafetyLayer.command``
(velocity level, discrete map), then the three solvers on the rows and state that step's map
evaluated (``J_q``, ``g_rows``; ``u_ref`` a random velocity reference). The state moves with the
layer's command.

Systems: the KUKA iiwa of ``pybullet_data`` with the origins of links 3 to 7 kept clear of spheres
(5 points x 10 spheres + 14 joint limits = 64 rows; 5 x 17 + 14 + the flange above a table = 100),
the 20-joint minitaur (``quadruped/minitaur_rainbow_dash_v1.urdf`` as one ``UrdfTree``; 20 joint
ranges, each foot's height and reach, 4 foot pairs apart: 40 rows), the generated chains 50 x 10 and
7 x 35 (``_common.chain_manifold``), the 7-joint 15-row arm and the circle.

Besides the medians: ``step``, the compiled step alone (one foreign call, no Python staging), and
the multiply-adds of the map's linear algebra per step by the cost model of its form (the low-rank
factor ``m n^2`` twice, solves ``4 m n`` a column for the correction, the chord steps and the
projection's ``k`` columns, the polar step ``3 nz k^2 + 10 k^3``; the dense form ``m^2 nz / 2 + m^3 / 6``
a factor, ``m^2 + m nz`` a column) with the GFlop/s they make at the step's median, beside a
single-thread dgemm (numpy, 256 x 256) timed in the same run. ``command_qp``: QP mode's command
(``SafetyLayer(..., mode="qp")``, velocity level, the same compiled library; its default solver, the compiled
step's own ``NAME_project``, or ``--qp-solver daqp`` for the Python DAQP workspace) at the
same state and action, interleaved with the rest; ``qp_over_map_daqp`` is its median over the sum of
the command's and DAQP's medians (issue 19: QP mode costs at most the map plus one DAQP solve);
``*_alone`` and ``qp_over_map_daqp_alone`` the same three replayed over the same steps each alone,
with nothing in between to evict their data from the caches; and
``qp_layer_s`` the QP layer's construction after the null-space layer's (``compile_s``, which compiles
or loads the cached library): a second compile would show there.
``--acceleration`` also times the acceleration-level layer's command at the same states, at rest.

The user's rows' share, which DAQP's time leaves out: ``user_rows`` and ``user_jacobian`` time the user's
rows and their Jacobian alone at each step's state (interleaved, and ``*_alone`` replayed): the Functions
the map calls (``e`` and ``jacobians``, read from its graph), compiled as the layer's library compiles them
(``codegen.generate``) and triggered through ``Function.buffer()``, less the median of an empty compiled Function's trigger
(``buffer_call``). ``user_calls`` counts the calls of each in the discrete velocity map's MX graph (absent
where the map is SX, its rows inlined), and ``user_floor_us`` is what those calls cost a step, from the
times alone (``user_floor_interleaved_us``: from the interleaved ones): a floor under the compiled step
that no change of the map's linear algebra moves, as long as the discrete map evaluates what it does.
``floor_over_daqp`` is it over DAQP's solve alone, ``floor_over_daqp_interleaved`` the interleaved floor
over DAQP's interleaved solve. ``qp_filter_us`` is a whole QP filter's step, interleaved: one call of
each and DAQP's solve; ``ratio_qp_filter`` the command over it.

A package without this benchmark's kernels runs it too, for a before-and-after in one scene:
``git worktree add /tmp/before COMMIT && PYTHONPATH=/tmp/before python benchmarks/qp_anchor.py ...``.

    python benchmarks/qp_anchor.py [--quick] [--steps 2000] [--systems kuka64,kuka100,...] [--acceleration]
                                   [--out ...]
"""
from __future__ import annotations

import importlib.util
import os
import runpy

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the dgemm anchor is single-threaded, as the step is

import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import arm_manifold, chain_manifold, circle_manifold, parser, stats, write_json  # noqa: E402
from roscom_opt import codegen, compact  # noqa: E402
from roscom_opt.discrete import CHORD_ITERATIONS  # noqa: E402
from roscom_opt.fastcall import BoundFunction  # noqa: E402
from roscom_opt.tangent import POLAR_ITERATIONS  # noqa: E402

DT, V_MAX, K_C = 0.01, 1.5, 10.0
# The anchors, by the module each needs; one that is not installed is left out and said so.
SOLVERS = {"daqp": "daqp", "proxqp": "proxsuite", "osqp": "osqp"}
SYSTEMS = "kuka64,kuka100,minitaur40,50x10,7x35,arm7,circle"
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


# ----- systems -----------------------------------------------------------------------------

def kuka_manifold(n_spheres: int, table: bool):
    """The iiwa among spheres (``examples/kuka_clutter.py``), tightened as the benchmark runs it."""
    cs, q0 = runpy.run_path(str(EXAMPLES / "kuka_clutter.py"))["scene"](n_spheres, table)
    return cs.tighten(0.99, "cvar"), q0


def minitaur_manifold():
    """The 20-joint minitaur as one tree: joint ranges, each foot's height and reach, four foot pairs apart."""
    import pybullet_data
    tree = ro.UrdfTree.from_urdf(f"{pybullet_data.getDataPath()}/quadruped/minitaur_rainbow_dash_v1.urdf")
    n = tree.n_joints
    q = ca.SX.sym("q", n)
    q0 = np.zeros(n)
    sides = ("front_rightR", "front_rightL", "front_leftL", "front_leftR",
             "back_rightR", "back_rightL", "back_leftL", "back_leftR")
    feet = [tree.frame_position(q, f"lower_leg_{s}_link") for s in sides]
    home = [np.array(v).ravel() for v in ca.Function("f", [q], feet)(q0)]
    cs = ro.ConstraintSet(q)
    for i in range(n):
        cs.add_inequality(f"{tree.joint_names[i]}_range", (q[i] - q0[i]) ** 2 - 1.0)
    for s, foot, h in zip(sides, feet, home):
        cs.add_inequality(f"{s}_height", h[2] - 0.1 - foot[2], noise=ro.Gaussian(0.0, 0.005))
        cs.add_inequality(f"{s}_reach", ca.sumsqr(foot - ca.DM(h)) - 0.15 ** 2)
    for a, b in ((0, 2), (1, 3), (4, 6), (5, 7)):
        gap = float(np.linalg.norm(home[a] - home[b]))
        cs.add_inequality(f"{sides[a]}_{sides[b]}_apart", (0.5 * gap) ** 2 - ca.sumsqr(feet[a] - feet[b]))
    return cs.tighten(0.99, "cvar"), q0


def build(name: str):
    if name == "kuka64":
        return kuka_manifold(10, False)
    if name == "kuka100":
        return kuka_manifold(17, True)
    if name == "minitaur40":
        return minitaur_manifold()
    if name == "arm7":
        return arm_manifold()
    if name == "circle":
        return circle_manifold()
    joints, rows = (int(v) for v in name.split("x"))
    return chain_manifold(joints, rows)


# ----- the cost model ----------------------------------------------------------------------

def lowrank(m) -> bool:
    """Whether the manifold's maps factor ``J J^T`` in its low-rank form (False for a package without it)."""
    return m.resolved_map_form == "compact" and getattr(compact, "lowrank", lambda rows, n: False)(m.n_rows, m.nq)


def multiply_adds(m) -> int:
    """Multiply-adds of one discrete velocity map's linear algebra, by the cost model of its form."""
    rows, n, nz, k = m.n_rows, m.nq, m.nz, m.tangent_dim
    if lowrank(m):
        factor, column = rows * n * n, 4 * rows * n
    else:
        factor, column = rows * rows * nz // 2 + rows ** 3 // 6, rows * rows + rows * nz
    polar = 3 * nz * k * k + (3 * POLAR_ITERATIONS - 2) * k ** 3
    if m.resolved_map_form == "compact" and hasattr(compact, "polar_multiply_adds"):
        polar = compact.polar_multiply_adds(rows, nz, k, lowrank(m))
    return 2 * factor + (1 + CHORD_ITERATIONS + k) * column + polar


def held_rows(m, out) -> int:
    """The rows a step's low-rank factor holds out of its block (``compact._lowrank_factor``: ``d_j`` at most
    ``BLOCK_THRESHOLD (1 + |u_j|^2)``, ``d_j = h'(s_j)^2``, 0 on rows without a slack), undamped."""
    J = out["J_q"].reshape(m.nq, m.n_rows).T
    d = np.zeros(m.n_rows)
    d[[i for i, r in enumerate(m.rows) if r.has_slack]] = np.asarray(m.slack.dh(out["s_sync"]), dtype=float).ravel() ** 2
    return int(np.sum(d <= getattr(compact, "BLOCK_THRESHOLD", np.inf) * (1.0 + np.sum(J * J, axis=1))))


# ----- the user's rows ---------------------------------------------------------------------

def user_functions(m) -> dict[str, tuple[ca.Function, int]] | None:
    """The user's rows (``e``) and their Jacobians (``jacobians``, sparse: ``[J_q, diag h'(s)]``) as one step of the
    discrete velocity map calls them, each with its number of calls, read from the map's MX graph; None where the
    map is SX (the rows inlined, nothing to count)."""
    f = m.functions["discrete_velocity_map"]
    if f.is_a("SXFunction"):
        return None
    found: dict[str, tuple[ca.Function, int]] = {}
    for i in range(f.n_instructions()):
        node = f.instruction_MX(i)
        if node.is_call() and node.which_function().name() in ("e", "jacobians"):
            fn = node.which_function()
            found[fn.name()] = (fn, found.get(fn.name(), (fn, 0))[1] + 1)
    return found


class UserRows:
    """The user's rows and their Jacobian alone, the very Functions the map calls (``user_functions``) compiled as
    the layer's library compiles them, each bound once (``fastcall.BoundFunction``) to a state written in place;
    ``triggers`` holds their triggers and that of a compiled Function that does nothing (``buffer_call``, the
    trigger's own cost). Where the map is SX, the manifold's ``constraint_rows`` and ``manifold_jacobian`` (the
    Jacobian dense: a few entries there) stand in.

    Not ``manifold_jacobian`` for an MX map: its dense ``rows x (n + rows)`` output (10700 numbers on KUKA 100)
    cost 5 to 10 us a call to write, against 1 us for the sparse Jacobian the map calls (in the step, timed by
    ``clock_gettime`` around its calls in the step's own C: ``step_profile.py --probe``).
    """

    def __init__(self, m, layer, called):
        x = ca.SX.sym("x")
        nothing = ca.Function("anchor_nothing", [x], [x])
        rows, jacobian = ((called["e"][0], called["jacobians"][0]) if called is not None
                          else (m.functions["constraint_rows"], m.functions["manifold_jacobian"]))
        lib = codegen.compile_functions({f.name(): f for f in (rows, jacobian, nothing)}, name="anchor_user_rows")
        self.q, self.s = np.zeros(m.nq), np.zeros(m.n_slack)
        x, p, r = (np.array(v, dtype=float) for v in (layer._x, layer._p, m.offsets))

        def bound(f: ca.Function, inputs) -> BoundFunction:
            return BoundFunction(lib[f.name()], dict(zip(lib[f.name()].name_in(), inputs)))

        self._bound = {"user_rows": bound(rows, [self.q, x, p, r]),
                       "user_jacobian": bound(jacobian, [self.q, self.s, x, p, r]),
                       "buffer_call": bound(nothing, [np.zeros(1)])}
        self.triggers = {key: f.trigger for key, f in self._bound.items()}

    def at(self, q, s):
        self.q[:], self.s[:] = q, s


# ----- the QP filters ------------------------------------------------------------------------

class Filters:
    """DAQP, ProxQP and OSQP set up once on the first step's rows, updated and solved every step."""

    def __init__(self, n: int, equality: np.ndarray):
        self.n, self.eq = n, equality
        self.m = equality.size
        self.daqp = self.prox = self.osqp = None
        self.u = {}

    def data(self, J, g, u_ref):
        rhs = -K_C * g
        lower = np.where(self.eq, rhs, -1e30)
        return J, rhs, lower, -u_ref

    def solve_daqp(self, J, rhs, lower, f):
        import daqp
        n = self.n
        bu = np.concatenate([np.full(n, V_MAX), rhs])
        bl = np.concatenate([np.full(n, -V_MAX), lower])
        if self.daqp is None:
            self.daqp = daqp.Model()
            sense = np.zeros(n + self.m, dtype=np.intc)
            sense[n:][self.eq] = 5
            self.daqp.setup(np.eye(n), f, J, bu, bl, sense)
        else:
            self.daqp.update(f=f, A=J, bupper=bu, blower=bl)
        x, _, flag, _ = self.daqp.solve()
        self.u["daqp"] = x if flag >= 1 else None

    def solve_proxqp(self, J, rhs, lower, f):
        from proxsuite import proxqp
        n, eq = self.n, self.eq
        A, b = J[eq], rhs[eq]
        C, l, u = J[~eq], lower[~eq], rhs[~eq]
        box = np.full(n, V_MAX)
        if self.prox is None:
            self.prox = proxqp.dense.QP(n, int(eq.sum()), int((~eq).sum()), True)
            self.prox.settings.eps_abs = 1e-9
            self.prox.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self.prox.init(np.eye(n), f, A, b, C, l, u, -box, box)
        else:
            self.prox.update(g=f, A=A, b=b, C=C, l=l, u=u)
        self.prox.solve()
        self.u["proxqp"] = self.prox.results.x

    def solve_osqp(self, J, rhs, lower, f):
        import osqp
        n = self.n
        A = sp.csc_matrix(np.vstack([np.eye(n), np.where(J == 0.0, 1e-300, J)]))  # a fixed pattern
        lo = np.concatenate([np.full(n, -V_MAX), lower])
        hi = np.concatenate([np.full(n, V_MAX), rhs])
        if self.osqp is None:
            self.osqp = osqp.OSQP()
            self.osqp.setup(P=sp.csc_matrix(np.eye(n)), q=f, A=A, l=lo, u=hi, eps_abs=1e-9, eps_rel=1e-9,
                            verbose=False, polishing=False, max_iter=10000)
        else:
            self.osqp.update(q=f, Ax=A.data, l=lo, u=hi)
        self.u["osqp"] = self.osqp.solve().x


def measure(name: str, steps: int, acceleration: bool, seed: int = 0, qp_solver: str = "auto") -> dict:
    t0 = time.perf_counter()
    m, q0 = build(name)
    built = time.perf_counter() - t0
    t0 = time.perf_counter()
    layer = ro.SafetyLayer(m, dt=DT, velocity_limit=V_MAX, compiled=True)
    compile_s = time.perf_counter() - t0
    # QP mode projects the null-space step's command: the same sources, so the cached library, no compile.
    t0 = time.perf_counter()
    qp_options = {} if qp_solver == "auto" else {"qp_solver": qp_solver}  # "auto": also a package without it
    qp_layer = ro.SafetyLayer(m, dt=DT, velocity_limit=V_MAX, compiled=True, mode="qp", **qp_options)
    qp_layer_s = time.perf_counter() - t0
    accel = ro.SafetyLayer(m, dt=DT, level="acceleration", velocity_limit=V_MAX, acceleration_limit=20.0,
                           compiled=True) if acceleration else None
    equality = np.array([not r.has_slack for r in m.rows])
    filters = Filters(m.nq, equality)
    rng = np.random.default_rng(seed)
    q = q0.copy()
    layer.reset(q)
    qp_layer.reset(q)
    if accel is not None:
        accel.reset(q, dq0=np.zeros(m.nq))
    clock = time.perf_counter_ns
    solvers = [k for k, module in SOLVERS.items() if importlib.util.find_spec(module) is not None]
    called = user_functions(m)
    user = UserRows(m, layer, called)
    names = ("command", "step", *solvers, "command_qp", *user.triggers) + (("acceleration",) if accel else ())
    times = {k: np.empty(steps) for k in names}
    c, ptr = layer._c, layer._pointers
    # The states are the benchmark's: the step is timed a second time from where the command left it, and
    # the acceleration layer is held at rest, so neither plant follows its own prediction.
    warnings.simplefilter("ignore", ro.errors.PlantMismatchWarning)
    history = []  # (action, state, the QP's data) of every step, replayed below for the times alone
    held = []  # per step, the rows the low-rank factor holds out of its block
    slacks = []  # per step, the slack the map synchronised to (the Jacobian's input)
    for i in range(steps):
        alpha = rng.uniform(-1, 1, layer.action_dim)
        t = clock()
        u = layer.command(alpha, q)
        times["command"][i] = clock() - t
        out = layer.outputs
        held.append(held_rows(m, out))
        J = out["J_q"].reshape(m.nq, m.n_rows).T.copy()
        data = filters.data(J, out["g_rows"].copy(), rng.uniform(-V_MAX, V_MAX, m.nq))
        history.append((alpha, q, data))
        # The same step again as one foreign call, from the state the command left (its own next step).
        t = clock()
        c.step(ptr["alpha"], ptr["q"], None, None, None, None, ptr["command"])
        times["step"][i] = clock() - t
        for solver in solvers:
            solve = getattr(filters, f"solve_{solver}")
            t = clock()
            solve(*data)
            times[solver][i] = clock() - t
        slacks.append(out["s_sync"].copy())
        user.at(q, slacks[-1])
        for key, trigger in user.triggers.items():
            t = clock()
            trigger()
            times[key][i] = clock() - t
        t = clock()  # QP mode at the same state and action (its own slack and basis, which follow that state)
        qp_layer.command(alpha, q)
        times["command_qp"][i] = clock() - t
        if accel is not None:  # the acceleration level at the same state, at rest
            t = clock()
            accel.command(alpha, q, np.zeros(m.nq))
            times["acceleration"][i] = clock() - t
        q = q + DT * u
    # Alone: each of the two modes, then DAQP, over the same steps again with nothing in between, so
    # that no other solver's data evicts theirs from the caches (the interleaved loop above does).
    alone = {}
    for key, lay in (("command_alone", layer), ("command_qp_alone", qp_layer)):
        lay.reset(q0)
        alone[key] = np.empty(steps)
        for i, (alpha, q, _) in enumerate(history):
            t = clock()
            lay.command(alpha, q)
            alone[key][i] = clock() - t
    if "daqp" in solvers:
        alone["daqp_alone"] = np.empty(steps)
        for i, (_, _, data) in enumerate(history):
            t = clock()
            filters.solve_daqp(*data)
            alone["daqp_alone"][i] = clock() - t
    for key, trigger in user.triggers.items():
        alone[f"{key}_alone"] = np.empty(steps)
        for i, ((_, q, _), s) in enumerate(zip(history, slacks)):
            user.at(q, s)
            t = clock()
            trigger()
            alone[f"{key}_alone"][i] = clock() - t
    times.update(alone)
    result = {k: stats(v / 1e3) for k, v in times.items()}
    macs = multiply_adds(m)
    result.update(held_rows_max=max(held), held_rows_mean=float(np.mean(held)))
    own = {key + alone: max(0.0, result[key + alone]["median_us"] - result["buffer_call" + alone]["median_us"])
           for key in ("user_rows", "user_jacobian") for alone in ("", "_alone")}
    result["user_own_us"] = own  # the medians less the trigger's own cost
    calls = None if called is None else {name: n for name, (_, n) in called.items()}
    if calls is not None:  # each against DAQP timed the same way: both alone (warm caches), both interleaved
        floor, interleaved = (calls["e"] * own["user_rows" + alone] + calls["jacobians"] * own["user_jacobian" + alone]
                              for alone in ("_alone", ""))
        result.update(user_calls=calls, user_floor_us=floor, user_floor_interleaved_us=interleaved)
        if "daqp" in result:
            result.update(floor_over_daqp=floor / result["daqp_alone"]["median_us"],
                          floor_over_daqp_interleaved=interleaved / result["daqp"]["median_us"])
    if "daqp" in result:
        result["qp_filter_us"] = own["user_rows"] + own["user_jacobian"] + result["daqp"]["median_us"]
        result["ratio_qp_filter"] = result["command"]["median_us"] / result["qp_filter_us"]
    result.update(rows=m.n_rows, joints=m.nq, tangent_dim=m.tangent_dim, form=m.resolved_map_form,
                  lowrank=lowrank(m),
                  multiply_adds=macs, gflops=2 * macs / (result["step"]["median_us"] * 1e3),
                  build_s=built, compile_s=compile_s, qp_layer_s=qp_layer_s, qp_solver=getattr(qp_layer, "qp_solver", None) or "daqp",
                  ratio_daqp=result["command"]["median_us"] / result["daqp"]["median_us"] if "daqp" in result
                  else None,
                  qp_over_map_daqp=result["command_qp"]["median_us"]
                  / (result["command"]["median_us"] + result["daqp"]["median_us"]) if "daqp" in result else None,
                  qp_over_map_daqp_alone=result["command_qp_alone"]["median_us"]
                  / (result["command_alone"]["median_us"] + result["daqp_alone"]["median_us"])
                  if "daqp" in result else None)
    return result


def dgemm_gflops(size: int = 256, repeats: int = 50) -> float:
    a, b = np.random.rand(size, size), np.random.rand(size, size)
    a @ b
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        t.append(time.perf_counter() - t0)
    return 2 * size ** 3 / np.median(t) / 1e9


def main(argv=None):
    ap = parser(__doc__, 2000)
    ap.add_argument("--systems", default=SYSTEMS, help=f"comma-separated (default {SYSTEMS})")
    ap.add_argument("--acceleration", action="store_true", help="also time the acceleration-level layer")
    ap.add_argument("--qp-solver", default="auto", help="QP mode's solver (default: the layer's default)")
    args = ap.parse_args(argv)
    systems = ["7x35", "circle"] if args.quick else args.systems.split(",")
    steps = 50 if args.quick else args.steps
    results = {"dgemm_gflops_before": dgemm_gflops()}
    print(f"single-thread dgemm 256: {results['dgemm_gflops_before']:.1f} GFlop/s")
    print(f"{'system':12s} {'rows':>4s} {'n':>3s} {'form':>8s} {'MACs':>8s} {'command':>8s} {'step':>8s} "
          f"{'GFlop/s':>7s} {'DAQP':>7s} {'cmd/DAQP':>8s} {'ProxQP':>7s} {'OSQP':>7s} {'QP mode':>8s} "
          f"{'QP/(cmd+DAQP)':>13s} {'alone: cmd':>10s} {'DAQP':>6s} {'QP mode':>7s} {'QP/(cmd+DAQP)':>13s} "
          f"{'compile s':>9s} {'QP layer s':>10s} {'rows alone':>5s} {'J alone':>5s} {'calls':>5s} {'floor':>6s} {'floor/DAQP':>10s} "
          f"{'interleaved':>13s} {'QP filter':>9s} {'cmd/filter':>10s}")
    for name in systems:
        r = measure(name, steps, args.acceleration, qp_solver=args.qp_solver)
        results[name] = r
        form = "lowrank" if r["lowrank"] else r["form"]
        anchor = {k: f"{r[k]['median_us']:7.1f}" if k in r else "    n/a" for k in SOLVERS}
        print(f"{name:12s} {r['rows']:4d} {r['joints']:3d} {form:>8s} {r['multiply_adds']:8d} "
              f"{r['command']['median_us']:8.1f} {r['step']['median_us']:8.1f} {r['gflops']:7.2f} "
              f"{anchor['daqp']} {r['ratio_daqp'] or float('nan'):8.2f} {anchor['proxqp']} {anchor['osqp']} "
              f"{r['command_qp']['median_us']:8.1f} {r['qp_over_map_daqp'] or float('nan'):13.2f} "
              + (f"{r['command_alone']['median_us']:10.1f} {r['daqp_alone']['median_us']:6.1f} "
                 f"{r['command_qp_alone']['median_us']:7.1f} {r['qp_over_map_daqp_alone']:13.2f} " if "daqp" in r
                 else "")
              + f"{r['compile_s']:9.1f} {r['qp_layer_s']:10.2f} "
              + f"{r['user_own_us']['user_rows_alone']:5.2f} {r['user_own_us']['user_jacobian_alone']:5.2f} "
              + (f"{r['user_calls']['e']:2d}+{r['user_calls']['jacobians']:<2d} {r['user_floor_us']:6.1f} "
                 f"{r.get('floor_over_daqp', float('nan')):10.2f} {r.get('floor_over_daqp_interleaved', float('nan')):13.2f} "
                 if "user_calls" in r else f"{'SX':>5s} {'':6s} {'':10s} {'':13s} ")
              + (f"{r['qp_filter_us']:9.1f} {r['ratio_qp_filter']:10.2f}" if "qp_filter_us" in r else "")
              + (f"  acceleration {r['acceleration']['median_us']:.1f}" if "acceleration" in r else ""), flush=True)
    results["dgemm_gflops_after"] = dgemm_gflops()
    print(f"single-thread dgemm 256: {results['dgemm_gflops_after']:.1f} GFlop/s (after); medians in us")
    write_json("qp_anchor", results, args.out, argv)


if __name__ == "__main__":
    main()
