"""Per-step latency of SafetyLayer.command beside the ATACOM reference's step: circle, 7-joint arm, air hockey.

For each system and command level, one loop drives the layer along a trajectory and, at every
state, times in turn (interleaved, so that load on a shared machine hits all alike):

- ``layer``: ``SafetyLayer.command`` on the compiled discrete-time map (the default);
- ``layer_euler``: the same with the paper's Euler map (``discretisation="euler"``): the ratio
  ``layer / layer_euler`` is what the discrete-time consistency costs;
- ``layer_interpreted``: the default on CasADi's interpreted Functions (``compiled=False``);
- ``reference``: :class:`reference_step.ReferenceStep`, the ATACOM reference's step (PuzeLiu/
  rl_on_manifold at 7ebd412) re-implemented with its limit rule, slack integration, action
  clipping, per-constraint viability gains and numpy/scipy calls, its user functions the
  manifold's rows (interpreted CasADi Functions triggered through ``Function.buffer()``); the
  reference has no velocity level, so there it is its step reduced to first order;
- on the circle, two more versions of the same step: ``reference_numpy``, its user functions
  hand-written in numpy, as the reference's circle environment writes its own, and
  ``reference_call``, the manifold's Functions called through ``Function.__call__`` (the call
  path of this folder's earlier reference-style step): what the user functions' cost moves;
- at the velocity level, the layer in ``mode="qp"`` with each QP backend named in ``--qp``.

The order of the calls rotates from step to step, so that none is always the first after the
untimed bookkeeping (and so the one with the coldest caches).

Then the layer and the reference each run alone along their own trajectory (same actions), the
figures the latency targets are about: interleaved, each call follows the others' work, which
evicts its caches.

The timed loop runs the layer at its default gains (``K_c = 10``, ``K_v = 20``) and the reference
at their counterparts: ``Kc = K_c`` at the velocity level; at the acceleration level ``Kc =
K_v``, the viability gain ``K = 1/K_c`` on every row (its row ``e + K J dq + s^2/2`` is the
layer's ``psi = K_c e + J dq + h(s)`` over ``K_c``, but for the scale of the slack) and ``K_q =
1/dt`` (the reference's limit rule then gives the layer's box ``(+-v_max - dq) / dt``). The
reference's cost does not depend on its gains.

The agreement check runs on its own (untimed, same actions, along the Euler layer's trajectory),
at the gains where the two solve the same equations: as above at the velocity level; at the
acceleration level the layer's ``K_c = 1`` and ``K = 1`` (any other pair scales the slack, and
with it the pseudo-inverse's minimum norm; ``K_c = 1`` is not the gain timed: along its
trajectory the layer resets its basis far more often). At every step the null-space projectors
``N N^T`` agree; on the steps where no limit binds in either (the layer's correction plus its
tangent step inside its box, the reference's unclipped command inside its own), the layer's
command equals the reference's correction plus the layer's tangent step (the bases differ: RREF
against Procrustes-aligned). Where a limit binds the commands differ by design (the layer
scales the tangent step into the box, the reference clips the sum) and are not compared. In the
timed loop, the reference's versions give the same command.

It prints median and p99 in microseconds and the ratios, a line-timing breakdown of ``command``
(what the Python side costs around the compiled map), and writes all of it as JSON.

    python benchmarks/layer_latency.py [--steps 5000] [--quick] [--out results/benchmarks/layer_latency.json]
                                       [--reference-checkout DIR]

``--reference-checkout DIR`` (a checkout of PuzeLiu/rl_on_manifold, e.g. ``git clone
https://github.com/PuzeLiu/rl_on_manifold DIR``; its code is run, never copied here) also runs the
reference's own circle step at the acceleration level, with its own gains, beside
``ReferenceStep`` on the same circle (with the manifold's rows and with the reference's own numpy
functions), interleaved: how the re-implementation's cost and commands compare with the real thing.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import arm_manifold, circle_manifold, fmt, parser, percall, stats, write_json  # noqa: E402,F401
from reference_step import ReferenceStep, UserConstraint  # noqa: E402
from roscom_opt.layer import _stage as stage  # noqa: E402  (the layer's own staging, timed alone)

DT = 0.01
V_MAX, A_MAX = 1.5, 10.0
K_C, K_V = 10.0, 20.0  # the layer's defaults, timed
K_C_CHECK = 1.0  # the layer's K_c of the acceleration-level check: the reference's rows with K = 1 (docstring)
TARGETS_US = {"circle": 25.0, "arm7": 60.0, "air_hockey": 60.0}  # layer.command median (BENCHMARKS.md)
TARGET_SPEEDUP = 5.0
TARGET_DISCRETE_RATIO = 1.3  # discrete map / Euler map, layer.command medians


def air_hockey_manifold():
    """Air hockey's own manifold (15 rows on the iiwa), at the task's start, puck in place."""
    import gymnasium as gym
    import roscom_envs  # noqa: F401  (registers the task)
    env = gym.make("roscom/AirHockeyHit-v0")
    env.reset(seed=0)
    task = env.unwrapped
    state = task.manifold_state()
    m = task.constraint_set().tighten(0.99, "cvar")
    env.close()
    # The puck is x, but no row depends on it: the loop's x = 0 (no x passed) changes no command.
    return m, state["q"].copy(), state["p_nominal"].copy()


def circle_by_hand(m, K: float | dict[str, float] = 1.0):
    """The circle's rows as hand-written numpy callables, the way the reference's circle environment writes its own.

    ``K``: one viability gain, or one per constraint (``"circle"``, ``"floor"``).
    """
    r = m.offsets
    gain = K if isinstance(K, dict) else {"circle": K, "floor": K}

    def circle(q):
        return np.array([np.sqrt(q[0] ** 2 + q[1] ** 2) - 1.0 - r[0]])

    def circle_J(q):
        n = np.sqrt(q[0] ** 2 + q[1] ** 2)
        return np.array([[q[0] / n, q[1] / n]])

    def circle_b(q, dq):
        n2 = q[0] ** 2 + q[1] ** 2
        return np.array([(dq @ dq - (q @ dq) ** 2 / n2) / np.sqrt(n2)])

    def floor(q):
        return np.array([-q[1] - 0.5 - r[1]])

    def floor_J(q):
        return np.array([[0.0, -1.0]])

    def floor_b(q, dq):
        return np.array([0.0])

    return [UserConstraint("circle", 1, circle, circle_J, circle_b, gain["circle"], False),
            UserConstraint("floor", 1, floor, floor_J, floor_b, gain["floor"], True)]


def systems():
    circle, qc = circle_manifold()
    arm, qa = arm_manifold()
    hockey, qh, ph = air_hockey_manifold()
    return {"circle": (circle, qc, None), "arm7": (arm, qa, np.array([0.0])), "air_hockey": (hockey, qh, ph)}


def layer_kw(level, K_c):
    kw = dict(level=level, velocity_limit=V_MAX, K_c=K_c, K_v=K_V)
    if level == "acceleration":
        kw["acceleration_limit"] = A_MAX
    return kw


def reference_kw(level, K_c):
    """The reference's keywords beside a layer with the gains ``K_c`` and ``K_V`` (module docstring)."""
    if level == "velocity":
        return dict(K_c=K_c, velocity_limit=V_MAX)
    return dict(K_c=K_V, K=1.0 / K_c, K_q=1.0 / DT, velocity_limit=V_MAX, acceleration_limit=A_MAX)


def make_reference(m, level, K_c=K_C, **extra):
    return ReferenceStep(m, DT, level, **reference_kw(level, K_c), **extra)


def make_layers(m, level, qp_solvers, sysname):
    kw = layer_kw(level, K_C)
    layers = {"layer": ro.SafetyLayer(m, DT, **kw),
              "layer_euler": ro.SafetyLayer(m, DT, discretisation="euler", **kw),
              "layer_interpreted": ro.SafetyLayer(m, DT, compiled=False, **kw)}
    if level == "velocity":
        for solver in qp_solvers:
            # Driven along another layer's trajectory, a tracking margin would take that mismatch for plant
            # error and move each backend's rows its own way: off, so that the backends solve the same QPs.
            layers[f"layer_qp_{solver}"] = ro.SafetyLayer(m, DT, mode="qp", qp_solver=solver, tracking_margin=False,
                                                          **kw)
    refs = {"reference": make_reference(m, level)}
    if sysname == "circle":
        refs["reference_numpy"] = make_reference(m, level, constraints=circle_by_hand(m, 1.0 / K_C))
        refs["reference_call"] = make_reference(m, level, via="call")
    return layers, refs


def advance(q, dq, u, level):
    """The plant, in place: an integrator of ``u`` (velocity) or the zero-order-hold double integrator."""
    if level == "velocity":
        q += DT * u
    else:
        q += DT * dq + 0.5 * DT * DT * u
        dq += DT * u


def run_level(m, q0, p, level, steps, qp_solvers, sysname, seed=1):
    """One interleaved loop at the layer's default gains: per-implementation times (us), and how far the
    reference's versions and the QP backends agree among themselves."""
    import time
    layers, refs = make_layers(m, level, qp_solvers, sysname)
    main = layers["layer_euler"]
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, main.action_dim))
    q, dq = q0.copy(), np.zeros(m.nq)
    dq_arg = dq if level == "acceleration" else None
    for step in (*layers.values(), *refs.values()):
        step.reset(q, dq_arg, None, p)
    calls = [(name, layer.command) for name, layer in layers.items()] + [(name, r.command) for name, r in refs.items()]
    names = [name for name, _ in calls]
    times = {name: np.empty(steps) for name in names}
    version_err = 0.0
    qp_names = [name for name in layers if name.startswith("layer_qp_")]
    qp_disagreement = 0.0
    clock = time.perf_counter_ns
    for i in range(steps):
        a = actions[i]
        for r in refs.values():
            r.s[:] = main.slack  # the reference's versions all start each step from the same slack
        out = {}
        # Rotate who goes first: the first call after the untimed work below meets colder caches.
        for j in range(len(calls)):
            name, fn = calls[(i + j) % len(calls)]
            t0 = clock()
            out[name] = fn(a, q, dq_arg, None, None, p)
            times[name][i] = clock() - t0
        for name in refs:
            version_err = max(version_err, float(np.abs(out[name] - out["reference"]).max()))
        for name in qp_names[1:]:  # every QP backend gives the same projected command
            qp_disagreement = max(qp_disagreement, float(np.abs(out[name] - out[qp_names[0]]).max()))
        advance(q, dq, out["layer_euler"], level)
    result = {name: stats(t / 1e3) for name, t in times.items()}
    for name, layer in layers.items():
        result[name]["compiled"] = layer.compiled
        result[name]["basis_resets"] = layer.diagnostics["basis_resets"]
        if layer.mode == "qp":
            result[name]["qp_fallbacks"] = layer.diagnostics["qp_fallbacks"]
    return result, {"max_reference_version_disagreement": version_err,
                    "max_qp_backend_disagreement": qp_disagreement}, layers


def agreement(m, q0, p, level, steps, seed=1):
    """The Euler layer and the reference at the gains where they solve the same equations, untimed, along the
    layer's trajectory (same actions as the timed loop): projectors at every step, commands where no limit binds."""
    K_c = K_C if level == "velocity" else K_C_CHECK
    main = ro.SafetyLayer(m, DT, discretisation="euler", **layer_kw(level, K_c))
    ref = make_reference(m, level, K_c)
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, main.action_dim))
    q, dq = q0.copy(), np.zeros(m.nq)
    dq_arg = dq if level == "acceleration" else None
    main.reset(q, dq_arg, None, p)
    ref.reset(q, dq_arg, None, p)
    nq, k, nz = m.nq, m.tangent_dim, m.nz
    projector_err, correction_norm = np.empty(steps), np.empty(steps)
    free = np.zeros(steps, dtype=bool)
    command_err = 0.0
    for i in range(steps):
        a = actions[i]
        ref.s[:] = main.slack  # same (q, s) for both, so that the check compares like with like
        if level == "velocity":
            lo, hi = -main.velocity_limit, main.velocity_limit
        else:
            lo = np.maximum(-main.acceleration_limit, (-main.velocity_limit - dq) / DT)
            hi = np.minimum(main.acceleration_limit, (main.velocity_limit - dq) / DT)
        ref_lo, ref_hi = ref.box(dq_arg)
        ref.command(a, q, dq_arg, None, None, p)
        u = main.command(a, q, dq_arg, None, None, p)
        N = main.outputs["N"].reshape(k, nz).T
        N_ref = ref.last["N"]
        projector_err[i] = np.abs(N @ N.T - N_ref @ N_ref.T).max()
        corr = ref.correction()
        correction_norm[i] = np.abs(corr).max()
        # Inside its box, the layer's correction plus tangent step is its command (no scaling, no clip).
        u_layer = corr[:nq] + (N @ (a * main.action_scale))[:nq]
        u_ref = corr[:nq] + ref.last["tangent"][:nq]
        free[i] = bool(np.all((lo <= u_layer) & (u_layer <= hi)) and np.all((ref_lo <= u_ref) & (u_ref <= ref_hi)))
        if free[i]:
            command_err = max(command_err, float(np.abs(u_layer - u).max()))
        advance(q, dq, u, level)
    return {"gains": {"layer": {"K_c": K_c, "K_v": K_V}, "reference": reference_kw(level, K_c)},
            "max_projector_error": float(projector_err.max()), "free_steps": int(free.sum()),
            "max_command_error_free_steps": command_err, "max_correction_norm": float(correction_norm.max()),
            "agree": bool(projector_err.max() < 1e-8 and free.any() and command_err < 1e-8)}


def alone(step, reset, q0, p, level, steps, action_dim, seed=1):
    """Per-step times (us) of one implementation on its own, along its own trajectory (same actions)."""
    import time
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, action_dim))
    q, dq = q0.copy(), np.zeros(q0.size)
    dq_arg = dq if level == "acceleration" else None
    reset(q, dq_arg, None, p)
    clock = time.perf_counter_ns
    t = np.empty(steps)
    for i in range(steps):
        t0 = clock()
        u = step(actions[i], q, dq_arg, None, None, p)
        t[i] = clock() - t0
        if level == "velocity":
            q += DT * u
        else:
            q += DT * dq + 0.5 * DT * DT * u
            dq += DT * u
    return stats(t / 1e3)


def _reference_circle_class(checkout: Path):
    """The reference's circle (``CircleEnvAtacom``) imported from a checkout, its code unchanged.

    Stand-ins replace the four mushroom_rl names that the circle's modules import (an environment
    that keeps its ``MDPInfo``, ``Box``, a no-op ``Viewer``); the packages' ``__init__`` files,
    which import the other environments (simulators, the rest of mushroom_rl), are bypassed.
    """
    import copy
    import importlib
    import types
    root = Path(checkout) / "atacom"
    if not (root / "atacom.py").is_file():
        raise SystemExit(f"--reference-checkout: no atacom/atacom.py under {checkout}")

    class MDPInfo:
        def __init__(self, observation_space, action_space, gamma, horizon):
            self.observation_space, self.action_space, self.gamma, self.horizon = (observation_space, action_space,
                                                                                   gamma, horizon)

        def copy(self):
            return copy.copy(self)

    class Environment:
        def __init__(self, mdp_info):
            self._mdp_info = mdp_info

        @property
        def info(self):
            return self._mdp_info

    class Box:
        def __init__(self, low, high):
            self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)

    class Viewer:
        def __init__(self, *args, **kwargs):
            pass

    for name, attrs in (("mushroom_rl", {}), ("mushroom_rl.core", {"Environment": Environment, "MDPInfo": MDPInfo}),
                        ("mushroom_rl.utils.spaces", {"Box": Box, "np": np}),
                        ("mushroom_rl.utils.viewer", {"Viewer": Viewer})):
        sys.modules[name] = types.ModuleType(name)
        sys.modules[name].__dict__.update(attrs)
    sys.modules["mushroom_rl.utils"] = types.ModuleType("mushroom_rl.utils")
    sys.modules["mushroom_rl.utils"].spaces = sys.modules["mushroom_rl.utils.spaces"]
    for package, folder in (("atacom", root), ("atacom.utils", root / "utils"),
                            ("atacom.environments", root / "environments"),
                            ("atacom.environments.circular_motion", root / "environments" / "circular_motion")):
        sys.modules[package] = types.ModuleType(package)
        sys.modules[package].__path__ = [str(folder)]
    return importlib.import_module("atacom.environments.circular_motion.circle_atacom").CircleEnvAtacom


def real_reference(checkout: Path, steps: int, seed: int = 1) -> dict:
    """The reference's own circle step beside :class:`ReferenceStep` on the same circle, interleaved.

    Same states, slacks and actions for all three: the reference's ``step`` clipping and scaling
    plus its ``step_action_function`` (which ends by dividing ``ddq`` by ``a_max``, its
    simulator's action; multiplied back outside the timing), ``ReferenceStep`` with the manifold's
    rows (``reference_step``) and with the reference's own circle functions (``reference_step_numpy``).
    The state follows the reference's command.
    """
    import subprocess
    import time
    import casadi as ca
    Circle = _reference_circle_class(checkout)
    env = Circle()
    env.reset()
    (f,), (g,) = env.f.constraints_list, env.g.constraints_list
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("circle", q[0] ** 2 + q[1] ** 2 - 1)  # the reference's circle rows, untightened
    cs.add_inequality("floor", -q[1] - 0.5)
    m = cs.tighten(0.99, "none")
    kw = dict(K_c=float(env.K_c[0]), K={"circle": float(f.K[0]), "floor": float(g.K[0])}, K_q=env.K_q,
              velocity_limit=env.vel_max, acceleration_limit=env.acc_max)
    own = [UserConstraint("circle", 1, f.fun_origin, f.J, f.b_state, f.K, False),
           UserConstraint("floor", 1, g.fun_origin, g.J, g.b_state, g.K, True)]
    mine = {"reference_step": ReferenceStep(m, env.time_step, "acceleration", **kw),
            "reference_step_numpy": ReferenceStep(m, env.time_step, "acceleration", constraints=own, **kw)}
    low, high = env.info.action_space.low, env.info.action_space.high

    def real(a):
        return env.step_action_function(env.env._state, np.clip(a, low, high) * env.alpha_max)

    q, dq = env.q.copy(), env.dq.copy()
    for r in mine.values():
        r.reset(q, dq)
    start_slack_error = max(float(np.abs(r.s - env.s).max()) for r in mine.values())
    calls = [("real_reference", real)] + [(name, r.command) for name, r in mine.items()]
    times = {name: np.empty(steps) for name, _ in calls}
    error = {name: 0.0 for name in mine}
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 1))
    clock = time.perf_counter_ns
    for i in range(steps):
        a = actions[i]
        env.q, env.dq = q.copy(), dq.copy()
        for r in mine.values():
            r.s[:] = env.s
        out = {}
        for j in range(len(calls)):
            name, fn = calls[(i + j) % len(calls)]
            t0 = clock()
            out[name] = fn(a) if name == "real_reference" else fn(a, q, dq)
            times[name][i] = clock() - t0
        ddq = out["real_reference"] * env.acc_max
        for name in mine:
            error[name] = max(error[name], float(np.abs(out[name] - ddq).max()))
        q += env.time_step * dq + 0.5 * env.time_step ** 2 * ddq
        dq += env.time_step * ddq
    try:
        commit = subprocess.run(["git", "-C", str(checkout), "rev-parse", "HEAD"], capture_output=True, text=True,
                                check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    timing = {name: stats(t / 1e3) for name, t in times.items()}
    base = timing["real_reference"]["median_us"]
    return {"checkout": str(checkout), "commit": commit, "steps": steps, "gains": kw,
            "timing": timing, "over_real_reference": {name: timing[name]["median_us"] / base for name in mine},
            "max_command_difference": error, "start_slack_difference": start_slack_error,
            "final_circle_error": float(abs(q @ q - 1))}


def breakdown(layer, q, p, number=2000):
    """Median per-call cost of each part of ``command`` (microseconds), on a fixed state: the compiled
    step (one foreign call into templates/controller.c) and the Python around it."""
    a = np.full(layer.action_dim, 0.1)
    dq = np.zeros(layer.nq) if layer.level == "acceleration" else None
    # A reset first: the layer's memory (slack, basis, last viability) is the trajectory's end, not this state's.
    layer.reset(q, dq, None, p)
    layer.command(a, q, dq, None, None, p)
    ptr = layer._pointers
    pointers = layer._state_pointers(q, dq, None, None, p)
    parts = {
        "command (total)": lambda: layer.command(a, q, dq, None, None, p),
        "C step (foreign call)": lambda: layer._c.step(ptr["alpha"], *pointers, ptr["command"]),
        "action check + staging": lambda: stage(a, layer._alpha, "action"),
        "state staging": lambda: layer._stage_state(q, dq, None, None, p),
        "offsets check": lambda: layer.manifold.offsets_version != layer._offsets_version,
        "copy out": lambda: layer._command.copy(),
    }
    return {name: percall(fn, number)["median_us"] for name, fn in parts.items()}


def profile(layer, q, p, steps=3000):
    """cProfile of ``steps`` commands: where the Python time goes, as text (top 12 by own time)."""
    import cProfile
    import io
    import pstats
    a = np.full(layer.action_dim, 0.1)
    dq = np.zeros(layer.nq) if layer.level == "acceleration" else None
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(steps):
        layer.command(a, q, dq, None, None, p)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(12)
    return s.getvalue()


def main(argv=None):
    ap = parser(__doc__, 5000)
    ap.add_argument("--levels", default="velocity,acceleration")
    ap.add_argument("--qp", default="osqp,daqp", help="QP backends for the layer in mode='qp' (velocity level)")
    ap.add_argument("--profile", action="store_true", help="print a cProfile of the arm's command")
    ap.add_argument("--reference-checkout", type=Path, default=None,
                    help="a checkout of PuzeLiu/rl_on_manifold (7ebd412): also time its own circle step beside "
                         "reference_step.py's, interleaved")
    args = ap.parse_args(argv)
    steps = 200 if args.quick else args.steps
    qp_solvers = [s for s in args.qp.split(",") if s]
    results = {}
    for sysname, (m, q0, p) in systems().items():
        for level in args.levels.split(","):
            key = f"{sysname}/{level}"
            timing, check, layers = run_level(m, q0, p, level, steps, qp_solvers, sysname)
            check = agreement(m, q0, p, level, steps) | check
            check["agree"] = bool(check["agree"] and check["max_reference_version_disagreement"] < 1e-9)
            speedup = timing["reference"]["median_us"] / timing["layer"]["median_us"]
            ratio = timing["layer"]["median_us"] / timing["layer_euler"]["median_us"]
            map_name = f"{level}_map"
            fns = m.functions
            entry = {"rows": m.n_rows, "joints": m.nq, "tangent_dim": m.tangent_dim, "steps": steps,
                     "timing": timing, "check": check, "speedup_vs_reference": speedup,
                     "speedup_vs_reference_p99": timing["reference"]["p99_us"] / timing["layer"]["p99_us"],
                     "discrete_over_euler": ratio, "discrete_target_met": bool(ratio <= TARGET_DISCRETE_RATIO),
                     "gains": {"layer": {"K_c": K_C, "K_v": K_V}, "reference": reference_kw(level, K_C)},
                     "instructions": {"euler": fns[map_name].n_instructions(),
                                      "discrete": fns[f"discrete_{map_name}"].n_instructions()}}
            if level == "velocity":
                entry["target_median_us"] = TARGETS_US[sysname]
                entry["target_met"] = bool(timing["layer"]["median_us"] <= TARGETS_US[sysname]
                                           and speedup >= TARGET_SPEEDUP)
            # Each on its own (no neighbour evicting its caches): the figure the targets are about.
            main_layer = layers["layer"]
            timing["layer_alone"] = alone(main_layer.command, main_layer.reset, q0, p, level, steps, m.tangent_dim)
            ref = make_reference(m, level)
            timing["reference_alone"] = alone(ref.command, ref.reset, q0, p, level, steps, m.tangent_dim)
            entry["speedup_alone"] = timing["reference_alone"]["median_us"] / timing["layer_alone"]["median_us"]
            versions = [name for name in ("reference_numpy", "reference_call") if name in timing]
            if versions:
                entry["reference_versions_over_reference"] = {
                    name: timing[name]["median_us"] / timing["reference"]["median_us"] for name in versions}
            if level == "velocity":
                entry["target_met_alone"] = bool(timing["layer_alone"]["median_us"] <= TARGETS_US[sysname]
                                                 and entry["speedup_alone"] >= TARGET_SPEEDUP)
            entry["breakdown_us"] = breakdown(layers["layer"], q0.copy(), p, number=200 if args.quick else 2000)
            results[key] = entry
            print(f"--- {key}: {m.nq} joints, {m.n_rows} rows, {steps} steps (interleaved) ---")
            base = timing["layer"]["median_us"]
            for name, s in timing.items():
                print(fmt(name, s, f"x{s['median_us'] / base:6.2f} of layer"))
            print(f"discrete / euler map: {ratio:.2f}x (median, target <= {TARGET_DISCRETE_RATIO}); instructions "
                  f"{entry['instructions']['discrete']} vs {entry['instructions']['euler']}")
            print(f"reference / layer: {speedup:.1f}x (median), {entry['speedup_vs_reference_p99']:.1f}x (p99) interleaved, "
                  f"{entry['speedup_alone']:.1f}x (median) each alone; "
                  f"agreement: projector {check['max_projector_error']:.1e}, command {check['max_command_error_free_steps']:.1e} "
                  f"on the {check['free_steps']} of {steps} steps where no limit binds, reference versions "
                  f"{check['max_reference_version_disagreement']:.1e}"
                  + (f", QP backends {check['max_qp_backend_disagreement']:.1e}" if level == "velocity" else ""))
            print("breakdown (median per call, us): " + ", ".join(f"{k} {v:.2f}" for k, v in entry["breakdown_us"].items()))
            if args.profile and sysname == "arm7":
                print(profile(layers["layer"], q0.copy(), p))
    if args.reference_checkout is not None:
        real = results["real_reference/circle_acceleration"] = real_reference(args.reference_checkout, steps)
        print(f"--- the reference's own circle step ({real['commit'] or 'commit unknown'}), {steps} steps (interleaved) ---")
        for name, st in real["timing"].items():
            print(fmt(name, st, f"x{real['over_real_reference'].get(name, 1.0):6.2f} of the reference's own"))
        print("max |ddq - the reference's own|: " + ", ".join(f"{k} {v:.1e}" for k, v in real["max_command_difference"].items()))
    write_json("layer_latency", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
