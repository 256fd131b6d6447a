"""The safety layer's step as a C controller: the sources a robot's controller builds, and the
library :class:`~roscom_opt.layer.SafetyLayer` runs, which are the same sources.

``templates/controller.c`` is the step around the generated map: the discrete-time (or Euler)
map, slack integration, the tangent basis carried from step to step with its SVD fallback
(one-sided Jacobi and an orthogonal Procrustes alignment, in C), the acceleration cascade's
restart, the tracking margin, non-finite input refusal and return codes. Only the Functions it
calls are generated (``NAME_functions.c``, renamed ``NAME_map``, ``NAME_jacobian``, ...), so
that two controllers link into one program.

- :func:`write_controller` writes the folder ``roscom codegen FILE.py --controller DIR`` makes:
  ``NAME_controller.h`` (the documented API), ``NAME_controller.c``, ``NAME_functions.c/.h``,
  ``NAME_params.c`` (the system file's layer options and start), ``main.c`` and a ``Makefile``.
- :class:`CompiledStep` compiles the same sources but ``NAME_params.c`` (cached by their hash, so a
  new noise estimate or eta reuses the library) and binds one workspace, held in numpy memory, by
  ctypes: the layer's arrays are views into it, and one step is one foreign call.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from .codegen import CFLAGS, CodegenError, cache_dir, check_name, compile_shared, find_compiler, generate, inside
from .errors import InvalidParameterError

TEMPLATES = Path(__file__).with_name("templates")
# Where each map input lives in the workspace (templates/controller.h).
_INPUTS = {"q": "ws->q", "s": "ws->s", "x": "ws->x", "p": "ws->p", "r": "ws->r", "dx": "ws->dx", "dq": "ws->dq",
           "N_prev": "ws->N_prev", "alpha": "ws->alpha", "K_c": "&ws->params.K_c", "K_v": "&ws->params.K_v",
           "v_max": "ws->params.velocity_limit", "a_max": "ws->params.acceleration_limit", "dt": "&ws->params.dt",
           "psi_prev": "ws->psi_prev", "predicted_prev": "ws->predicted_prev", "q_predicted_prev": "ws->q_predicted_prev",
           "v_lo": "ws->v_lo", "v_hi": "ws->v_hi"}
# Return codes (templates/controller.h).
WARN_BASIS_RESET, WARN_RANK_DEFICIENT, WARN_BOX_BINDING, WARN_CASCADE_RESTART, WARN_START_OUTSIDE = 1, 2, 4, 8, 16
WARN_ACTION_CLIPPED, WARN_TRACKING_CAPPED, WARN_INFEASIBLE, WARN_PLANT_MISMATCH = 32, 64, 128, 256
ERR_NULL_ARGUMENT, ERR_NOT_INITIALISED, ERR_NONFINITE_INPUT, ERR_NONFINITE_OUTPUT, ERR_BASIS, ERR_EVALUATION, \
    ERR_PARAMETER, ERR_ACTION_RANGE, ERR_INFEASIBLE, ERR_QP_INFEASIBLE, ERR_QP_ITERATIONS = \
    -1, -2, -3, -4, -5, -6, -7, -8, -9, -10, -11
PROJECTED = 1  # NAME_projection_rows, NAME_project: a QP must move, or moved, the command
ARGUMENTS = {1: "alpha", 2: "q", 3: "dq", 4: "x", 5: "dx", 6: "p", 7: "u", 8: "r", 9: "workspace", 10: "params"}
PARAMETERS = {1: "dt", 2: "K_c", 3: "K_v", 4: "velocity_limit", 5: "acceleration_limit", 6: "action_scale",
              7: "offsets", 8: "tracking", 9: "actuator", 10: "mismatch_tolerance/mismatch_steps"}


@dataclass(frozen=True)
class StepOptions:
    """The numbers a step runs with: a :class:`~roscom_opt.layer.SafetyLayer`'s, as the C ``NAME_params``."""

    dt: float
    K_c: float
    K_v: float
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray
    action_scale: np.ndarray
    offsets: np.ndarray
    tracking: bool
    tracking_min_samples: int
    tracking_refresh: int
    tracking_kappa: np.ndarray
    tracking_sigma: np.ndarray
    tracking_cap: np.ndarray
    actuator_rate: np.ndarray  # per joint, 1 for none; the delay is compiled in (ControllerSource)
    actuator_delay: int
    mismatch_tolerance: float
    mismatch_steps: int
    strict_actions: bool = False
    strict: bool = False


QP_FALLBACKS = ("nullspace", "stop", "raise")  # NAME_qp_fallback's values, in order


@dataclass(frozen=True)
class QPOptions:
    """QP mode as a system file's layer sets it, for a controller folder (``NAME_params.c``)."""

    on: bool
    gamma: float
    tolerance: float
    fallback: str

    @classmethod
    def of(cls, layer) -> "QPOptions":
        return cls(layer.mode == "qp", layer.qp_gamma, layer.qp_tolerance, layer.qp_fallback)


class ControllerSource:
    """The C of one manifold's controller at one level and discretisation (null-space mode)."""

    def __init__(self, manifold, level: str, discretisation: str, name: str, delay: int = 0):
        self.manifold, self.level, self.discretisation = manifold, level, discretisation
        self.delay = int(delay)  # the declared actuator's: the pending commands' array is sized by it
        self.name = check_name(name)
        discrete = discretisation == "discrete"
        self.cascade = discrete and level == "acceleration"
        every = manifold.functions
        # Role -> the manifold's Function; the rows and positions coincide at the velocity level.
        self.roles = {"map": ("discrete_" if discrete else "") + f"{level}_map", "jacobian": "manifold_jacobian",
                      "rows": "constraint_rows" if level == "velocity" else "viability_rows",
                      "positions": "constraint_rows"}
        if self.cascade:
            self.roles["start"] = "discrete_acceleration_start"
        self._c_names = {source: f"{self.name}_{source}" for source in dict.fromkeys(self.roles.values())}
        self.map = every[self.roles["map"]]
        self.outputs = {}
        offset = 0
        for i in range(self.map.n_out()):
            self.outputs[self.map.name_out(i)] = (offset, self.map.nnz_out(i))
            offset += self.map.nnz_out(i)
        self.n_out = offset

    @property
    def projection_order(self) -> list[int]:
        """The rows in QP mode's order (``NAME_projection_rows``): held equalities first, then the slack rows."""
        rows = self.manifold.rows
        return [i for i, row in enumerate(rows) if not row.has_slack] + [i for i, row in enumerate(rows) if row.has_slack]

    def key(self) -> tuple:
        """Everything the files are written from: equal keys, equal C."""
        return self.manifold.build_key(), self.level, self.discretisation, self.name, self.delay

    @functools.cached_property
    def functions(self) -> list[ca.Function]:
        """The Functions the step calls, under their C names (traced only when C is written)."""
        every = self.manifold.functions
        return [_renamed(every[source], c_name) for source, c_name in self._c_names.items()]

    # ---- the files -------------------------------------------------------------------------------
    def _substitute(self, text: str, source: str) -> str:
        m = self.manifold
        sizes = self.functions
        upper = self.name.upper()
        values = {
            "@UNAME@": self.name.upper(), "@ROW_TABLE@": self._row_table(),
            "@ROW_NAMES@": ", ".join(json.dumps(row.label) for row in m.rows),  # C string literals
            "@ROW_SIGNS@": ", ".join("1" if row.sign > 0 else "-1" for row in m.rows),
            "@NAME@": self.name, "@VERSION@": _package_version(), "@SOURCE@": source, "@LEVEL@": self.level,
            "@DISCRETISATION@": self.discretisation, "@NQ@": str(m.nq), "@NX@": str(m.nx), "@NP@": str(m.np),
            "@N_ROWS@": str(m.n_rows), "@N_SLACK@": str(m.n_slack), "@ACTION_DIM@": str(m.tangent_dim),
            "@ACCELERATION@": str(int(self.level == "acceleration")),
            "@DISCRETE@": str(int(self.discretisation == "discrete")), "@DELAY@": str(self.delay),
            "@RANK_TOL@": _c_double(m.rank_tol), "@SLACK_EXP@": str(int(m.slack.kind == "exp")),
            "@SLACK_BETA@": _c_double(m.slack.beta),
            "@SLACK_ROWS@": ", ".join(str(int(i)) for i in m.slack_rows) or "0",
            "@PROJECTION_ORDER@": ", ".join(str(i) for i in self.projection_order) or "0",
            "@OUTPUT_NAMES@": ", ".join(self.outputs),
            "@WORK_SIZES@": "\n".join([
                f"#define {upper}_N_OUT {max(self.n_out, 1)} /* the map's outputs, back to back */",
                f"#define {upper}_SZ_ARG {max(max(f.sz_arg() for f in sizes), 1)}",
                f"#define {upper}_SZ_RES {max(max(f.sz_res() for f in sizes), 1)}",
                f"#define {upper}_SZ_IW {max(f.sz_iw() for f in sizes)}",
                f"#define {upper}_SZ_W {max(f.sz_w() for f in sizes)}", ""]),
            "@GLUE@": self._glue(),
        }
        for key, value in values.items():
            text = text.replace(key, value)
        return text.replace("@MACRO_ALIASES@", self._aliases(text))

    def _aliases(self, header: str) -> str:
        """``#define name_X NAME_X`` for every uppercase macro the header defines (none when the name is uppercase)."""
        upper = self.name.upper()
        if upper == self.name:
            return ""
        lines = []
        for macro, argument in re.findall(rf"#define {upper}_(\w+)(\(\w+\))?", header):
            if macro != "CONTROLLER_H":
                lines.append(f"#define {self.name}_{macro}{argument} {upper}_{macro}{argument}")
        return "\n".join(lines)

    def _row_table(self) -> str:
        """The rows as a comment: index, label, the constraint's kind, and the sign."""
        cs = self.manifold.constraint_set
        lines = [" * row  sign  label (constraint kind)"]
        for i, row in enumerate(self.manifold.rows):
            c = cs[row.constraint]
            kind = ("band" if row.has_slack else "held equality") if c.is_equality else "inequality"
            label = row.label.replace("*/", "* /")  # a name must not end the comment
            lines.append(f" * {i:3d}  {'+1' if row.sign > 0 else '-1'}    {label} ({kind})")
        return "/*\n" + "\n".join(lines) + "\n */"

    def tightening(self, offsets: np.ndarray) -> str:
        """The tightening a controller was generated with: risk, eta, each row's offset and margin, as C."""
        m, upper = self.manifold, self.name.upper()
        cs = m.constraint_set
        lines = [f"/* Tightening at generation: risk {m.risk}; each row's eta, offset r (the tightened upper bound of",
                 " * sign * expr) and margin (how far r lies inside the untightened bound: 0 for an inequality,",
                 " * the tolerance for a band edge). A held equality has no margin: the layer holds f = r.",
                 f" * {self.name}_set_offsets replaces r at run time (a new noise estimate); eta and risk are the file's.",
                 " * row  eta        offset r            margin"]
        for i, row in enumerate(m.rows):
            c = cs[row.constraint]
            raw = c.tolerance if c.is_equality else 0.0
            margin = "-" if not row.has_slack else f"{raw - offsets[i]:.6g}"
            lines.append(f" * {i:3d}  {m.eta[c.name]:<9.6g}  {offsets[i]:<18.10g}  {margin}")
        lines.append(" */")
        lines.append(f'#define {upper}_RISK "{m.risk}"')
        lines.append(f"#define {upper}_ROW_ETA {{{', '.join(repr(m.eta[row.constraint]) for row in m.rows)}}}")
        lines.append(f"#define {upper}_ROW_OFFSETS {{{', '.join(_c_double(v) for v in offsets)}}} "
                     f"/* = {self.name}_default_params.offsets */")
        return "\n".join(lines)

    def _glue(self) -> str:
        lines = ["/* The map's outputs in ws->out (generated). */"]
        for out_name, (offset, _) in self.outputs.items():
            lines.append(f"#define OUT_{out_name.upper()} {offset}")
        lines.append("static const struct { const char* name; long offset; long length; } outputs[] = {")
        lines += [f'    {{"{n}", {o}, {k}}},' for n, (o, k) in self.outputs.items()]
        lines.append("};")
        results = {"jacobian": {"J_z": "ws->J_z", "J_x": "ws->J_x"}, "rows": {"rows": "ws->rows"},
                   "positions": {"rows": "ws->positions"}, "start": {"psi_start": "ws->psi_start"}}
        for role, source in self.roles.items():
            fn = self.manifold.functions[source]
            lines.append(f"static int call_{role}({self.name}_workspace* ws) {{")
            for i in range(fn.n_in()):
                lines.append(f"  ws->arg[{i}] = {_INPUTS[fn.name_in(i)]};")
            for i in range(fn.n_out()):
                target = (f"ws->out + OUT_{fn.name_out(i).upper()}" if role == "map"
                          else results[role][fn.name_out(i)])
                lines.append(f"  ws->res[{i}] = {target};")
            lines.append(f"  return {self._c_names[source]}(ws->arg, ws->res, ws->iw, ws->w, 0);")
            lines.append("}")
        return "\n".join(lines)

    def write_step(self, directory: Path, source: str, offsets: np.ndarray | None = None) -> list[Path]:
        """``NAME_controller.h``, ``NAME_controller.c`` and ``NAME_functions.c/.h``: the step itself.

        ``offsets``: the tightening to record in the header (a controller's); without them the header
        says the offsets are set at run time, so that one library serves every tightening.
        """
        directory.mkdir(parents=True, exist_ok=True)
        functions = generate(self.functions, directory, f"{self.name}_functions", prefix=f"{self.name}_")
        # CasADi's calling convention passes every work pointer to every Function, used or not.
        functions.write_text('#pragma GCC diagnostic ignored "-Wunused-parameter"\n' + functions.read_text())
        written = [functions, directory / f"{self.name}_functions.h"]
        for template, target in (("controller.h", f"{self.name}_controller.h"),
                                 ("controller.c", f"{self.name}_controller.c")):
            path = inside(directory, target)
            text = (TEMPLATES / template).read_text().replace("@TIGHTENING@", (
                "/* The tightening (params.offsets) is set at run time. */" if offsets is None
                else self.tightening(np.asarray(offsets, dtype=float))))
            path.write_text(self._substitute(text, source))
            written.append(path)
        return written

    def write_params(self, directory: Path, source: str, options: StepOptions, start: Mapping[str, np.ndarray],
                     qp: "QPOptions") -> Path:
        """``NAME_params.c``: ``options`` as ``NAME_default_params``, the start, QP mode's options, and ``NAME_init``."""
        m = self.manifold

        def array(values, n):
            values = np.asarray(values, dtype=float).reshape(-1)
            return "{" + (", ".join(_c_double(v) for v in values) if n else "0") + "}"

        params = ",\n".join([
            f"  .dt = {_c_double(options.dt)}", f"  .K_c = {_c_double(options.K_c)}",
            f"  .K_v = {_c_double(options.K_v)}",
            f"  .velocity_limit = {array(options.velocity_limit, m.nq)}",
            f"  .acceleration_limit = {array(options.acceleration_limit, m.nq)}",
            f"  .action_scale = {array(options.action_scale, m.tangent_dim)}",
            f"  .offsets = {array(options.offsets, m.n_rows)}",
            f"  .tracking = {int(options.tracking)}",
            f"  .tracking_min_samples = {int(options.tracking_min_samples)}",
            f"  .tracking_refresh = {int(options.tracking_refresh)}",
            f"  .tracking_kappa = {array(options.tracking_kappa, m.n_rows)}",
            f"  .tracking_sigma = {array(options.tracking_sigma, m.n_rows)}",
            f"  .tracking_cap = {array(options.tracking_cap, m.n_rows)}",
            f"  .strict_actions = {int(options.strict_actions)}", f"  .strict = {int(options.strict)}",
            f"  .actuator_rate = {array(options.actuator_rate, m.nq)}",
            f"  .mismatch_tolerance = {_c_double(options.mismatch_tolerance)}",
            f"  .mismatch_steps = {int(options.mismatch_steps)}"])
        text = self._substitute((TEMPLATES / "controller_params.c").read_text(), source)
        text = text.replace("@PARAMS@", params)
        for key, value in (("@QP@", str(int(qp.on))), ("@QP_GAMMA@", _c_double(qp.gamma)),
                           ("@QP_TOLERANCE@", _c_double(qp.tolerance)),
                           ("@QP_FALLBACK@", str(QP_FALLBACKS.index(qp.fallback)))):
            text = text.replace(key, value)
        for key, n in (("q0", m.nq), ("dq0", m.nq), ("x0", m.nx), ("dx0", m.nx), ("p0", m.np)):
            text = text.replace(f"@{key.upper()}@", array(start[key], n)[1:-1])
        path = inside(directory, f"{self.name}_params.c")
        path.write_text(text)
        return path


def write_controller(system, directory, name: str = "roscom_controller") -> list[Path]:
    """The controller folder of a :class:`~roscom_opt.system_file.System` (``roscom codegen --controller``).

    The system file must define ``layer_options`` (at least ``dt``): a controller's period, level,
    limits and gains are part of its safety promise, so none is guessed. With ``mode="qp"`` the folder's
    ``main.c`` projects every step's command (``NAME_project``) with the file's ``qp_gamma``,
    ``qp_tolerance`` and ``qp_fallback``, which ``NAME_params.c`` records.
    """
    path = getattr(system, "path", "the system")
    if not system.layer_options:
        raise InvalidParameterError(
            f"{path} defines no `layer_options`: a C controller needs its control period and level fixed, e.g. "
            "layer_options = {'dt': 0.01, 'level': 'velocity', 'velocity_limit': 2.0}")
    if "dt" not in system.layer_options:
        raise InvalidParameterError(f"{path}: `layer_options` has no 'dt' (the control period the map is built for)")
    qp_solver = system.layer_options.get("qp_solver", "auto")
    if system.layer_options.get("mode") == "qp" and qp_solver not in ("auto", "compiled"):
        raise InvalidParameterError(f"{path}: layer_options qp_solver={qp_solver!r} is a Python solver; the C "
                                    "controller projects with its own (NAME_project): leave qp_solver out")
    name = check_name(name)
    # Interpreted: checks every option, names a bad level or limit (and QP mode's solver is then Python's).
    layer = system.layer(compiled=False, **({"qp_solver": "auto"} if qp_solver == "compiled" else {}))
    layer.reset(system.q0, system.dq0, system.x0, system.p0, system.dx0)  # the tracking cap at the start
    directory = Path(directory)
    options = layer.step_options()
    source = ControllerSource(system.manifold, layer.level, layer.discretisation, name, options.actuator_delay)
    label = Path(str(path)).name
    options = layer.step_options()
    written = source.write_step(directory, label, options.offsets)
    start = {"q0": system.q0, "dq0": system.dq0, "x0": system.x0, "dx0": system.dx0, "p0": system.p0}
    written.append(source.write_params(directory, label, options, start, QPOptions.of(layer)))
    main = inside(directory, "main.c")
    main.write_text(source._substitute((TEMPLATES / "controller_example.c").read_text(), label))
    makefile = inside(directory, "Makefile")
    makefile.write_text((TEMPLATES / "controller.mk").read_text().replace("@NAME@", name))
    return written + [main, makefile]


class ProjectionHarness:
    """The step's projection solver (``NAME_project``'s) alone, as a program, for tests and benchmarks: it solves
    ``min |d|^2  s.t.  lower <= [I; A] d <= upper`` on given data of a manifold's sizes and times each solve."""

    NAME = "harness"

    def __init__(self, manifold, directory):
        self.nq, self.n_rows = manifold.nq, manifold.n_rows
        self.directory = Path(directory)
        source = ControllerSource(manifold, "velocity", "discrete", self.NAME)
        source.write_step(self.directory, "the projection harness")
        program = inside(self.directory, "harness.c")
        program.write_text(source._substitute((TEMPLATES / "projection_harness.c").read_text(), "the harness"))
        run = subprocess.run([find_compiler(), "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-unused-function", "-o",
                              "harness", "harness.c", f"{self.NAME}_functions.c", "-lm"], cwd=self.directory,
                             capture_output=True, text=True)
        if run.returncode:
            raise CodegenError(f"the projection harness did not compile in {self.directory}:\n{run.stderr[-2000:]}")

    def solve(self, problems) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(codes, ns, d)`` for ``problems``, an iterable of ``(A, lower, upper)``, in order."""
        with open(self.directory / "problems.bin", "wb") as f:
            count = 0
            for A, lower, upper in problems:
                for a, shape in ((A, (self.n_rows, self.nq)), (lower, (self.nq + self.n_rows,)),
                                 (upper, (self.nq + self.n_rows,))):
                    np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), shape)).tofile(f)
                count += 1
        subprocess.run([str(self.directory / "harness")], cwd=self.directory, check=True)
        solutions = np.fromfile(self.directory / "solutions.bin").reshape(count, 2 + self.nq)
        return solutions[:, 0].astype(int), solutions[:, 1], solutions[:, 2:]


# ---- the library the layer calls ---------------------------------------------------------------

def _structs(nq: int, action_dim: int, n_rows: int):
    d = ctypes.c_double

    class Params(ctypes.Structure):
        _fields_ = [("dt", d), ("K_c", d), ("K_v", d), ("velocity_limit", d * max(nq, 1)),
                    ("acceleration_limit", d * max(nq, 1)), ("action_scale", d * max(action_dim, 1)),
                    ("offsets", d * max(n_rows, 1)), ("tracking", ctypes.c_int),
                    ("tracking_min_samples", ctypes.c_long), ("tracking_refresh", ctypes.c_long),
                    ("tracking_kappa", d * max(n_rows, 1)), ("tracking_sigma", d * max(n_rows, 1)),
                    ("tracking_cap", d * max(n_rows, 1)), ("strict_actions", ctypes.c_int), ("strict", ctypes.c_int),
                    ("actuator_rate", d * max(nq, 1)), ("mismatch_tolerance", d), ("mismatch_steps", ctypes.c_long)]

    class Diagnostics(ctypes.Structure):
        _fields_ = [("steps", ctypes.c_long), ("basis_resets", ctypes.c_long), ("cascade_restarts", ctypes.c_long),
                    ("plant_mismatches", ctypes.c_long), ("smallest_pivot", d), ("predicted_excess", d),
                    ("tracking_margin", d), ("start_violation", d),
                    ("actions_clipped", ctypes.c_long), ("infeasible_steps", ctypes.c_long),
                    ("tracking_capped", ctypes.c_int), ("rank_deficient", ctypes.c_int), ("bad_argument", ctypes.c_int),
                    ("status", ctypes.c_int)]

    class Head(ctypes.Structure):  # the workspace's first members, as templates/controller.h lays them out
        _fields_ = [("params", Params), ("diagnostics", Diagnostics), ("ready", ctypes.c_int),
                    ("has_prediction", ctypes.c_int)]

    return Params, Diagnostics, Head


# The carried members that end the carried part of the workspace (templates/controller.h): each must lie
# before its scratch, which a Checkpoint leaves out.
_CARRIED_LAST = ("N_prev", "psi_prev", "innovation_sums", "pending", "lag_velocity")


class CompiledStep:
    """One controller workspace in numpy memory, stepped by the compiled ``templates/controller.c``."""

    NAME = "roscom_layer"

    def __init__(self, manifold, level: str, discretisation: str, options: StepOptions, directory=None):
        source = ControllerSource(manifold, level, discretisation, self.NAME, options.actuator_delay)
        library = _compile(source, directory)
        self._lib = lib = ctypes.CDLL(str(library))
        prefix = self.NAME
        vp, c_int = ctypes.c_void_p, ctypes.c_int
        self._step = getattr(lib, f"{prefix}_step")
        self._step.argtypes, self._step.restype = [vp] * 8, c_int
        self._reset = getattr(lib, f"{prefix}_reset")
        self._reset.argtypes, self._reset.restype = [vp] * 6, c_int
        self._set_offsets = getattr(lib, f"{prefix}_set_offsets")
        self._set_offsets.argtypes, self._set_offsets.restype = [vp] * 2, c_int
        self._projection_rows = getattr(lib, f"{prefix}_projection_rows")
        self._projection_rows.argtypes = [vp, ctypes.c_double, ctypes.c_double, vp, vp, vp, vp]
        self._projection_rows.restype = c_int
        self._project = getattr(lib, f"{prefix}_project")
        self._project.argtypes, self._project.restype = [vp, ctypes.c_double, ctypes.c_double, vp], c_int
        self._init = getattr(lib, f"{prefix}_init_params")
        self._init.argtypes, self._init.restype = [vp] * 6, c_int
        size = getattr(lib, f"{prefix}_workspace_size")
        size.restype = ctypes.c_ulong
        member = getattr(lib, f"{prefix}_member")
        member.argtypes, member.restype = [vp, ctypes.c_char_p, ctypes.POINTER(ctypes.c_long)], vp
        self._size = int(size())
        self._memory = np.zeros(self._size + 64, dtype=np.uint8)
        address = self._memory.ctypes.data
        self.address = address + (-address) % 64
        self._view = self._memory[self.address - address:][:self._size]
        Params, Diagnostics, Head = _structs(manifold.nq, manifold.tangent_dim, manifold.n_rows)
        self._head = Head.from_address(self.address)
        self.diagnostics = self._head.diagnostics

        def view(name: str, ctype=ctypes.c_double) -> np.ndarray:
            length = ctypes.c_long()
            pointer = member(self.address, name.encode(), ctypes.byref(length))
            if not pointer:
                raise CodegenError(f"the compiled controller has no member {name!r}")
            return np.ctypeslib.as_array((ctype * max(length.value, 1)).from_address(pointer))[:length.value]

        self.view = view
        out = view("out")
        self.outputs = {k: out[o:o + n] for k, (o, n) in source.outputs.items()}
        # The members up to the first of the scratch (positions, as templates/controller.h lays them out):
        # the options, the diagnostics and what a step carries to the next.
        carried = member(self.address, b"positions", ctypes.byref(ctypes.c_long())) - self.address
        for name in _CARRIED_LAST:
            length = ctypes.c_long()
            pointer = member(self.address, name.encode(), ctypes.byref(length))
            if not pointer or pointer - self.address + ctypes.sizeof(ctypes.c_double) * length.value > carried:
                raise CodegenError(f"the controller's member {name!r} lies in its scratch; "
                                   "templates/controller.h must keep the carried state before 'positions'")
        self._carried = self._view[:carried]
        self._out = out
        self.params = Params()
        self._set_params(options)
        if self._init(self.address, ctypes.addressof(self.params), None, None, None, None) < 0:
            raise InvalidParameterError(f"controller option {PARAMETERS.get(self.diagnostics.bad_argument)!r} "
                                        "is out of range")

    def _set_params(self, o: StepOptions) -> None:
        p = self.params
        p.dt, p.K_c, p.K_v = o.dt, o.K_c, o.K_v
        for field, values in (("velocity_limit", o.velocity_limit), ("acceleration_limit", o.acceleration_limit),
                              ("action_scale", o.action_scale), ("offsets", o.offsets),
                              ("tracking_kappa", o.tracking_kappa), ("tracking_sigma", o.tracking_sigma),
                              ("tracking_cap", o.tracking_cap), ("actuator_rate", o.actuator_rate)):
            target = getattr(p, field)
            for i, v in enumerate(np.asarray(values, dtype=float).reshape(-1)):
                target[i] = v
        p.tracking, p.tracking_min_samples, p.tracking_refresh = int(o.tracking), o.tracking_min_samples, \
            o.tracking_refresh
        p.strict_actions, p.strict = int(o.strict_actions), int(o.strict)
        p.mismatch_tolerance, p.mismatch_steps = o.mismatch_tolerance, o.mismatch_steps

    def reset(self, q, dq, x, dx, p) -> int:
        return self._reset(self.address, q, dq, x, dx, p)

    def set_offsets(self, r) -> int:
        return self._set_offsets(self.address, r)

    def step(self, alpha, q, dq, x, dx, p, u) -> int:
        return self._step(self.address, alpha, q, dq, x, dx, p, u)

    def projection_rows(self, gamma: float, tolerance: float, u_ref, A, lower, upper) -> int:
        """QP mode's data after a step (``NAME_projection_rows``): 0 where ``u_ref`` stands, PROJECTED where a QP
        must move it."""
        return self._projection_rows(self.address, gamma, tolerance, u_ref, A, lower, upper)

    def project(self, gamma: float, tolerance: float, u) -> int:
        """QP mode after a step (``NAME_project``): the command at ``u`` projected in place; 0 where it stands,
        PROJECTED where it moved, ERR_QP_INFEASIBLE or ERR_QP_ITERATIONS where the solve failed (nothing moved)."""
        return self._project(self.address, gamma, tolerance, u)

    @property
    def memory(self) -> np.ndarray:
        """The workspace's bytes (a view): a copy of them is the controller's whole state."""
        return self._view

    @property
    def ready(self) -> bool:
        return bool(self._head.ready)


class Checkpoint:
    """What a step of a :class:`CompiledStep` changes that outlives it, copied into buffers allocated once: the
    carried state (with the options and diagnostics) and the outputs, not the scratch (the Jacobians, the SVD's
    and CasADi's work vectors), which is most of a workspace (220 kB at 7 joints x 64 rows) and which no step
    reads before writing. QP mode saves one before every step, so that a projection that raises can put the
    step back."""

    def __init__(self, step: CompiledStep):
        self._regions = (step._carried, step._out)
        self._saved = tuple(np.empty_like(region) for region in self._regions)

    def save(self) -> None:
        for region, saved in zip(self._regions, self._saved):
            saved[...] = region

    def restore(self) -> None:
        for region, saved in zip(self._regions, self._saved):
            region[...] = saved


# The libraries this process loaded, by what their sources are made from: a second layer on the same
# system neither writes nor hashes its C again.
_libraries: dict[tuple, Path] = {}


def _compile(source: ControllerSource, directory=None) -> Path:
    """The step's shared library: generated into a staging folder, cached by the hash of its sources."""
    key = source.key()
    if directory is None and key in _libraries and _libraries[key].is_file():
        return _libraries[key]
    staging = Path(directory) if directory else cache_dir() / "staging" / f"controller-{os.getpid()}"
    files = source.write_step(staging, "roscom_opt.SafetyLayer")
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(files)) + repr(CFLAGS).encode()).hexdigest()[:16]
    target = Path(directory) if directory else cache_dir() / digest
    target.mkdir(parents=True, exist_ok=True)
    library = target / f"lib{source.name}.so"
    if not library.is_file():
        tmp = target / f".lib{source.name}.{os.getpid()}.so"
        compile_shared([p for p in files if p.suffix == ".c"], tmp, include=staging)
        os.replace(tmp, library)  # atomic: a concurrent loader never sees a half-written library
    if not directory:
        shutil.rmtree(staging, ignore_errors=True)
        _libraries[key] = library
    return library


def _renamed(fn: ca.Function, name: str) -> ca.Function:
    """``fn`` under another C name (SX re-traced as it is; an MX Function wrapped)."""
    inputs = fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in()
    return ca.Function(name, inputs, fn.call(inputs), fn.name_in(), fn.name_out())


def _c_double(value: float) -> str:
    value = float(value)
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    if math.isnan(value):
        raise InvalidParameterError("a controller option is NaN")
    return repr(value)


def _package_version() -> str:
    from .version import __version__
    return __version__


__all__ = ["ControllerSource", "CompiledStep", "StepOptions", "write_controller"]
