"""Where the compiled ``SafetyLayer.command`` spends its time, part by part (issue 19's systems).

For each system of ``qp_anchor.py`` (default: the KUKA scenes with 64 and 100 rows and the 7 x 35
chain), with the discrete map, at the velocity level as ``qp_anchor.py`` runs it, or with ``--level
acceleration`` at the acceleration level (acceleration limit 20, the double integrator under the
zero-order hold, so that the joints move and meet their velocity rows):

- ``command`` and ``step`` are medians of interleaved calls, in this process: the layer's command,
  and the compiled step alone (one foreign call, no staging); their difference is the Python side
  of ``SafetyLayer.command`` (staging the action and the state, the ctypes call, the returned copy);
- the step's parts come from ``perf record -e cpu-clock:u`` on a child process that runs the same
  steps: the CPU time of each symbol of the layer's library (and of libm, which only the step calls
  in the loop), per step. CasADi's internal Functions (``casadi_fN``) are named after the Function
  they implement, read from the generated C. The parts:

  - ``factor``: the low-rank (or dense) factorisations of ``J J^T`` (the map's, the chord's);
  - ``solves``: the correction's and the chord iterations' solves with one right-hand side;
  - ``projection``: ``N_prev - J^+ J N_prev``; ``polar``: the basis' Newton-Schulz steps;
  - ``rows e``, ``Jacobian``: the user's rows and their Jacobian (CasADi SX, as generated);
  - ``map glue``: the map's own MX body (element-wise loops over the rows, calls, copies) and
    CasADi's helpers (``casadi_mtimes``, ``casadi_copy``, ...); ``other Functions``: the rest of
    its internal Functions (box share, switches);
  - ``controller``: ``templates/controller.c`` around the map (checks, carry, copies);
  - ``libm``: sin, cos, sqrt, fmax.

  The profiler records only while the child steps: it is enabled through a control FIFO after the
  layer is built and reset, so that neither the build (CasADi's own evaluations) nor the start's
  SVD is spread over the steps. The parts are CPU time under the profiler (sampling and the load
  slow the child down), so they add up to more than the medians; read them as shares of the step.

Needs ``perf`` (Linux, ``perf_event_paranoid`` <= 2); without it the table has the medians only.

``--before CHECKOUT`` (the root of another checkout of the package, say ``git worktree add /tmp/before
COMMIT``) builds that checkout's library of each system in a child process and loads it beside this
one's, into a second layer of this package (the library lays out its workspace, but both must have this
``controller.h``'s parameters and diagnostics): their commands
are timed interleaved on the same states, in one process, so that the load hits both alike, and the
largest difference of their commands is printed (0 where the change kept the bits).

``--probe`` times the user's Functions inside the step itself, where perf's shares cannot be read as
times (a function gcc specialised for the map is sampled under its clone, and a Function timed alone
is not the call the step makes: its own output layout, its own caches). The step's C is written as
the layer writes it; each of the user's Functions (``e``, ``jacobians``, ``drift``:
``codegen.USER_ROWS_FUNCTIONS``) is renamed and called through a wrapper that reads
``clock_gettime`` before and after and adds the time and the call to exported counters; the library
is compiled with the layer's flags and loaded into a second layer, whose commands are interleaved
with the unprobed layer's on the same states. Printed: each Function's calls a step and its mean time
a call in the step (including one clock read, about 20 ns), ``floor``, the user's Functions' time a
step, the probed command over the unprobed one (the probe's own cost), and the largest difference
of their commands (0: the probe changes no number).

    python benchmarks/step_profile.py [--systems kuka64,kuka100,7x35] [--steps 5000] [--before CHECKOUT | --probe]
                                      [--level velocity|acceleration] [--quick] [--out ...]
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import ctypes  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import RESULTS, parser, stats, write_json  # noqa: E402
from qp_anchor import DT, V_MAX, build  # noqa: E402
from roscom_opt.codegen import USER_ROWS_FUNCTIONS, compile_shared  # noqa: E402
from roscom_opt.controller import CompiledStep, ControllerSource  # noqa: E402
from roscom_opt.plant_task import integrate  # noqa: E402

SYSTEMS = "kuka64,kuka100,7x35"
PARTS = ("factor", "solves", "projection", "polar", "rows e", "Jacobian", "map glue", "other Functions",
         "controller", "libm")
# A generated Function's signature comment, then its definition.
_SIGNATURE = re.compile(r"/\* (\w+):\([^\n]*\n(?:ROSCOM_LARGE_FUNCTION )?(?:static )?int casadi_(f\d+)\(")


ACCELERATION_LIMIT = 20.0
OUTPUT = {"velocity": "step_profile.json", "acceleration": "step_profile_acceleration.json"}  # by default, in RESULTS
# --probe: a wrapper in place of one generated Function, timing each call into exported counters.
_PROBE = """double probe_{name}_ns = 0.0;
long probe_{name}_calls = 0;
static int casadi_{symbol}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  struct timespec start, stop;
  int flag;
  clock_gettime(CLOCK_MONOTONIC, &start);
  flag = casadi_{symbol}_probed(arg, res, iw, w, mem);
  clock_gettime(CLOCK_MONOTONIC, &stop);
  probe_{name}_ns += (double)(stop.tv_sec - start.tv_sec) * 1e9 + (double)(stop.tv_nsec - start.tv_nsec);
  ++probe_{name}_calls;
  return flag;
}}
"""


def new_layer(m, level: str):
    if level == "velocity":
        return ro.SafetyLayer(m, dt=DT, velocity_limit=V_MAX, compiled=True)
    return ro.SafetyLayer(m, dt=DT, level="acceleration", velocity_limit=V_MAX,
                          acceleration_limit=ACCELERATION_LIMIT, compiled=True)


def layer_for(name: str, level: str):
    m, q0 = build(name)
    layer = new_layer(m, level)
    layer.reset(q0, dq0=np.zeros(m.nq))
    return m, q0, layer


class Plant:
    """The exact plant the layer models (``plant_task.integrate``), and the state a command of its level takes."""

    def __init__(self, q0, level: str):
        self.q, self.dq, self._level = q0.copy(), np.zeros_like(q0), level

    def state(self) -> tuple:
        return (self.q, self.dq) if self._level == "acceleration" else (self.q,)

    def apply(self, u) -> None:
        self.q, self.dq = integrate(self._level, self.q, self.dq, u, DT)


def run_steps(layer, q0, steps: int, level: str, seed: int = 0, alone: bool = True) -> dict:
    """``steps`` commands along a random-action trajectory, each followed by the same step as one foreign call
    (``alone``; else the commands only). The lone step starts from the workspace the command left and
    the workspace is put back after it, so that the trajectory is the commands' own."""
    rng = np.random.default_rng(seed)
    c, ptr = layer._c, layer._pointers
    dq = ptr["dq"] if level == "acceleration" else None
    clock = time.perf_counter_ns
    command, step = np.empty(steps), np.empty(steps)
    saved = np.empty_like(c.memory)
    plant = Plant(q0, level)
    for i in range(steps):
        alpha = rng.uniform(-1, 1, layer.action_dim)
        t = clock()
        u = layer.command(alpha, *plant.state())
        command[i] = clock() - t
        if alone:
            saved[:] = c.memory
            t = clock()
            c.step(ptr["alpha"], ptr["q"], dq, None, None, None, ptr["command"])
            step[i] = clock() - t
            c.memory[:] = saved
        plant.apply(u)
    return {"command": stats(command / 1e3), "step": stats(step / 1e3)}


def function_names(m, level: str) -> dict[str, str]:
    """``fN`` -> the name of the Function that CasADi's ``casadi_fN`` implements, from the generated C."""
    with tempfile.TemporaryDirectory() as tmp:
        ControllerSource(m, level, "discrete", CompiledStep.NAME).write_step(Path(tmp), "step_profile")
        text = (Path(tmp) / f"{CompiledStep.NAME}_functions.c").read_text()
    return {symbol: name for name, symbol in _SIGNATURE.findall(text)}


def part_of(dso: str, symbol: str, names: dict[str, str]) -> str | None:
    """The part a sampled symbol belongs to, None outside the step."""
    if dso.startswith("libm"):
        return "libm"
    if not dso.startswith("lib" + CompiledStep.NAME):
        return None
    symbol = symbol.split("@")[0].split(".")[0]
    if symbol.startswith("rk_lowrank_factor") or "chol" in symbol:
        return "factor"
    if symbol.startswith(("rk_lowrank_solve", "pinv_apply")):
        return "solves"
    if symbol.startswith(("rk_lowrank_project", "project")):
        return "projection"
    if symbol.startswith(("rk_polar", "polar", "rk_rowspace_polar")):
        return "polar"  # the row-space kernel holds its projection too
    prefix = CompiledStep.NAME + "_"
    if symbol.startswith(prefix + "_f"):
        name = names.get(symbol[len(prefix) + 1:], "")
        if name in ("e", "jacobians") or "_e_rows" in name:  # _e_rows: the swept Jacobian's passes
            return "rows e" if name == "e" else "Jacobian"
        part = part_of(dso, name, names) if name else "controller"
        return "other Functions" if part == "controller" else part  # an internal Function no kernel claims
    if symbol.startswith(prefix + "discrete_") or symbol.startswith(prefix + "_"):
        return "map glue"  # the map's body (casadi_f0, inlined in its entry point) and CasADi's helpers
    return "controller"


def profile(name: str, steps: int, level: str, names: dict[str, str]) -> dict[str, float] | None:
    """Microseconds of CPU time per step in each part, by ``perf record`` of a child that runs the steps."""
    perf = shutil.which("perf")
    if perf is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        data, control, ack = Path(tmp) / "perf.data", Path(tmp) / "control", Path(tmp) / "ack"
        os.mkfifo(control)
        os.mkfifo(ack)
        child = [sys.executable, __file__, "--child", name, "--steps", str(steps), "--level", level]
        done = subprocess.run([perf, "record", "-q", "-e", "cpu-clock:u", "-F", "5000", "-D", "-1",
                               f"--control=fifo:{control},{ack}", "-o", str(data), "--", *child],
                              capture_output=True, text=True, env=dict(os.environ, STEP_PROFILE_CONTROL=str(control),
                                                                       STEP_PROFILE_ACK=str(ack)))
        if done.returncode != 0:
            print(f"perf record failed: {done.stderr[-500:]}")
            return None
        report = subprocess.run([perf, "report", "-i", str(data), "--stdio", "--no-children", "--sort", "dso,symbol",
                                 "--percent-limit", "0"], capture_output=True, text=True).stdout
    total = float(re.search(r"Event count \(approx\.\): (\d+)", report)[1])  # ns of CPU time
    parts = dict.fromkeys(PARTS, 0.0)
    for line in report.splitlines():
        found = re.match(r"\s*([\d.]+)%\s+(\S+)\s+\[\.\]\s+(\S+)", line)
        if found:
            part = part_of(found[2], found[3], names)
            if part is not None:
                parts[part] += float(found[1]) / 100 * total / steps / 1e3
    return parts


def child(name: str, steps: int, level: str) -> None:
    _, q0, layer = layer_for(name, level)
    control, ack = os.environ.get("STEP_PROFILE_CONTROL"), os.environ.get("STEP_PROFILE_ACK")
    if control:  # under profile(): start recording now that the layer is built and reset
        with open(control, "w") as fifo:
            fifo.write("enable\n")
        with open(ack) as fifo:
            fifo.readline()
    times = run_steps(layer, q0, steps, level, alone=False)
    print(f"profiled: {steps} commands, median {times['command']['median_us']:.1f} us")


# The checkout goes first on the child's path: ``python -c`` puts the working directory there, and a
# package in it (this checkout's, when run from its root) would otherwise be the one built as "before".
_BUILD_BEFORE = """
import sys
sys.path[:0] = [{checkout!r}, {bench!r}]
import roscom_opt as ro
if not ro.__file__.startswith({checkout!r}):
    raise SystemExit("--before: the child imported roscom_opt from " + ro.__file__ + ", not from {checkout}")
from step_profile import build, new_layer
from roscom_opt.controller import CompiledStep
m, q0 = build({name!r})
CompiledStep(m, {level!r}, "discrete", new_layer(m, {level!r}).step_options(), directory={directory!r})
"""


def against(name: str, checkout: Path, steps: int, level: str, seed: int = 0) -> dict:
    """This checkout's command and ``checkout``'s library's, interleaved on the same states (see ``--before``)."""
    m, q0, layer = layer_for(name, level)
    with tempfile.TemporaryDirectory() as tmp:
        code = _BUILD_BEFORE.format(checkout=str(checkout.resolve()) + os.sep, bench=str(Path(__file__).resolve().parent),
                                    name=name, level=level, directory=tmp)
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
        earlier = new_layer(m, level)
        earlier._c = CompiledStep(m, level, "discrete", earlier.step_options(), directory=tmp)
        earlier._bind_compiled_step()
        earlier.reset(q0, dq0=np.zeros(m.nq))
        now, then, difference = interleaved_commands(layer, earlier, q0, steps, level, seed)
    return {"command": stats(now / 1e3), "before": stats(then / 1e3), "max_command_difference": difference}


def interleaved_commands(layer, other, q0, steps: int, level: str, seed: int = 0):
    """Both layers' commands on the same random actions and states (the first's trajectory), one call each in
    turn: their times in ns and the largest difference of their commands."""
    rng = np.random.default_rng(seed)
    clock = time.perf_counter_ns
    first, second = np.empty(steps), np.empty(steps)
    plant, difference = Plant(q0, level), 0.0
    for i in range(steps):
        alpha = rng.uniform(-1, 1, layer.action_dim)
        t = clock()
        u = layer.command(alpha, *plant.state())
        first[i] = clock() - t
        t = clock()
        v = other.command(alpha, *plant.state())
        second[i] = clock() - t
        difference = max(difference, float(np.abs(u - v).max()))
        plant.apply(u)
    return first, second, difference


def _probed(text: str, symbols: dict[str, str]) -> tuple[str, list[str]]:
    """``text`` (the step's generated C) with each of ``symbols`` (name -> ``fN``) timed by a wrapper (``_PROBE``)."""
    probed = []
    for name, symbol in symbols.items():
        head = re.search(rf"static int casadi_{symbol}\(const casadi_real\*\* arg, casadi_real\*\* res, "
                         rf"casadi_int\* iw, casadi_real\* w, int mem\) {{", text)
        if head is None:
            continue
        end = text.index("\n}\n", head.end()) + 3
        definition = text[head.start():end].replace(f"casadi_{symbol}(", f"casadi_{symbol}_probed(", 1)
        text = text[:head.start()] + definition + _PROBE.format(name=name, symbol=symbol) + text[end:]
        probed.append(name)
    if probed:
        text = "#define _POSIX_C_SOURCE 199309L\n#include <time.h>\n" + text
    return text, probed


def probe(name: str, steps: int, level: str, seed: int = 0) -> dict:
    """The user's Functions timed inside the step (see ``--probe``), the probed layer interleaved with the plain one."""
    m, q0, layer = layer_for(name, level)
    symbols = {v: k for k, v in function_names(m, level).items() if v in USER_ROWS_FUNCTIONS}
    with tempfile.TemporaryDirectory() as tmp:
        # Written and built in one folder, probed in another: a library loaded once stays loaded, and
        # dlopen of the same path would hand back the unprobed one.
        plain, directory = Path(tmp) / "plain", Path(tmp) / "probed"
        CompiledStep(m, level, "discrete", layer.step_options(), directory=plain)
        shutil.copytree(plain, directory)
        (library,) = directory.glob("lib*.so")
        library.unlink()
        sources = sorted(directory.glob("*.c"))
        probed = []
        for source in sources:
            text, found = _probed(source.read_text(), symbols)
            source.write_text(text)
            probed += found
        compile_shared(sources, library, include=directory)
        # The probed library is in place, so this writes the plain C beside it and loads the probed one.
        timed = new_layer(m, level)
        timed._c = CompiledStep(m, level, "discrete", timed.step_options(), directory=directory)
        timed._bind_compiled_step()
        timed.reset(q0, dq0=np.zeros(m.nq))
        counters = ctypes.CDLL(str(library))
        for f in probed:  # the reset's own calls (its start) are not the steps'
            ctypes.c_double.in_dll(counters, f"probe_{f}_ns").value = 0.0
            ctypes.c_long.in_dll(counters, f"probe_{f}_calls").value = 0
        unprobed, with_probe, difference = interleaved_commands(layer, timed, q0, steps, level, seed)
        functions = {}
        for f in probed:
            ns = ctypes.c_double.in_dll(counters, f"probe_{f}_ns").value
            calls = ctypes.c_long.in_dll(counters, f"probe_{f}_calls").value
            functions[f] = {"calls_per_step": calls / steps, "us_per_call": ns / max(calls, 1) / 1e3}
    return {"command": stats(unprobed / 1e3), "probed": stats(with_probe / 1e3), "functions": functions,
            "floor_us": sum(f["calls_per_step"] * f["us_per_call"] for f in functions.values()),
            "max_command_difference": difference}


def main(argv=None):
    ap = parser(__doc__, 5000)
    ap.add_argument("--systems", default=SYSTEMS, help=f"comma-separated (default {SYSTEMS})")
    ap.add_argument("--before", type=Path, default=None, help="another checkout's root: its step against this one's")
    ap.add_argument("--probe", action="store_true", help="time the user's Functions inside the step")
    ap.add_argument("--level", choices=("velocity", "acceleration"), default="velocity",
                    help="the layer's command level (default velocity)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)  # the profiled process
    args = ap.parse_args(argv)
    if args.child:
        return child(args.child, args.steps, args.level)
    systems = ["7x35"] if args.quick else args.systems.split(",")
    steps = 200 if args.quick else args.steps
    results = {}
    if args.before:
        print(f"{'system':8s} {'rows':>4s} {'before':>8s} {'now':>8s} {'now/before':>10s} {'max |du|':>9s}"
              f"   (medians of interleaved commands, us; now: {Path(ro.__file__).parent.parent}, before: {args.before})")
        for name in systems:
            r = results[name] = against(name, args.before, steps, args.level)
            before, now = r["before"]["median_us"], r["command"]["median_us"]
            print(f"{name:8s} {build(name)[0].n_rows:4d} {before:8.1f} {now:8.1f} {now / before:10.2f} "
                  f"{r['max_command_difference']:9.1e}", flush=True)
        write_json("step_profile", results, args.out or RESULTS / OUTPUT[args.level], argv)
        return None
    if args.probe:
        print(f"{'system':8s} {'rows':>4s} {'command':>8s} {'probed':>8s} {'ratio':>6s} {'floor':>6s} {'max |du|':>9s}"
              "   user Functions in the step: calls a step x us a call (medians of interleaved commands, us)")
        for name in systems:
            r = results[name] = probe(name, steps, args.level)
            calls = "  ".join(f"{f} {v['calls_per_step']:.2f} x {v['us_per_call']:.2f}" for f, v in r["functions"].items())
            print(f"{name:8s} {build(name)[0].n_rows:4d} {r['command']['median_us']:8.1f} {r['probed']['median_us']:8.1f} "
                  f"{r['probed']['median_us'] / r['command']['median_us']:6.2f} {r['floor_us']:6.1f} "
                  f"{r['max_command_difference']:9.1e}   {calls}", flush=True)
        write_json("step_profile", results, args.out or RESULTS / OUTPUT[args.level], argv)
        return None
    print(f"{'system':8s} {'rows':>4s} {'command':>8s} {'step':>7s} {'Python':>7s} "
          + " ".join(f"{p:>10s}" for p in PARTS) + f" {'sum':>7s}   (us a step; parts: CPU time by perf)")
    for name in systems:
        m, q0, layer = layer_for(name, args.level)
        times = run_steps(layer, q0, steps, args.level)
        parts = profile(name, steps, args.level, function_names(m, args.level))
        command, step = times["command"]["median_us"], times["step"]["median_us"]
        results[name] = dict(times, rows=m.n_rows, joints=m.nq, parts=parts, python_us=command - step)
        shown = " ".join(f"{parts[p]:10.1f}" for p in PARTS) + f" {sum(parts.values()):7.1f}" if parts else "(no perf)"
        print(f"{name:8s} {m.n_rows:4d} {command:8.1f} {step:7.1f} {command - step:7.1f} {shown}", flush=True)
    write_json("step_profile", results, args.out or RESULTS / OUTPUT[args.level], argv)


if __name__ == "__main__":
    main()
