"""A user's system in one Python file: the constraints, the start, the layer's options, the plant.

``roscom verify --constraints FILE.py`` and ``roscom codegen FILE.py`` read the
same file. It is executed (so load only files you trust) and must define:

- ``constraints`` (a :class:`~roscom_opt.ConstraintSet`, tightened with the
  command's ``--eta`` and ``--risk``) or ``manifold`` (a
  :class:`~roscom_opt.ConstraintManifold`, used as it is);
- ``q0``: a start inside the tightened set.

It may define ``dq0``, ``x0``, ``dx0`` (a constant velocity of ``x``), ``p0``,
``layer_options`` (keyword arguments of :class:`~roscom_opt.SafetyLayer`: ``dt``,
``level``, the limits, ``K_c``, ``actuator``, ...) and ``plant``: a function
``plant(q, dq, u, dt, rng) -> (q, dq)``, or an actuator (``ro.FirstOrderLag(0.7)``),
for a plant that does not execute the command as the layer was told. Without
``plant`` the plant is the exact one through the declared ``layer_options["actuator"]``.
"""
from __future__ import annotations

import runpy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .actuator import Actuator
from .constraints import ConstraintSet
from .errors import EmptySetError, InvalidParameterError, SystemFileError
from .manifold import ConstraintManifold

DEFAULT_DT = 0.01


@dataclass
class System:
    """What a system file defines, checked and with every optional part filled in."""

    path: Path
    manifold: ConstraintManifold
    q0: np.ndarray
    dq0: np.ndarray
    x0: np.ndarray
    dx0: np.ndarray
    p0: np.ndarray
    layer_options: dict = field(default_factory=dict)
    plant: Callable | Actuator | None = None
    tightened_in_file: bool = False  # the file defines `manifold`: its eta and risk are its own

    @property
    def dt(self) -> float:
        return float(self.layer_options.get("dt", DEFAULT_DT))

    @property
    def level(self) -> str:
        return str(self.layer_options.get("level", "velocity"))

    def layer(self, **overrides):
        """A :class:`~roscom_opt.SafetyLayer` on this system with its ``layer_options`` (and ``overrides``)."""
        from .layer import SafetyLayer

        options = {"dt": DEFAULT_DT, **self.layer_options, **overrides}
        try:
            return SafetyLayer(self.manifold, **options)
        except TypeError as exc:  # an unknown keyword in layer_options
            raise SystemFileError(f"{self.path}: layer_options {sorted(self.layer_options)} do not fit "
                                  f"SafetyLayer: {exc}") from exc
        except InvalidParameterError as exc:
            raise SystemFileError(f"{self.path}: layer_options: {exc}") from exc


def load_system(path, eta: float = 0.99, risk: str = "cvar") -> System:
    """Execute ``path`` and return its :class:`System`; every fault names the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such system file: {path}")
    try:
        namespace = runpy.run_path(str(path))
    except Exception as exc:
        raise SystemFileError(f"{path} raised {type(exc).__name__} when executed: {exc}") from exc
    manifold = namespace.get("manifold")
    constraints = namespace.get("constraints")
    if manifold is not None and not isinstance(manifold, ConstraintManifold):
        raise SystemFileError(f"{path}: `manifold` must be a ConstraintManifold, got {type(manifold).__name__}")
    if manifold is None:
        if constraints is None:
            raise SystemFileError(f"{path} defines neither `constraints` (a ConstraintSet) nor `manifold` "
                                  "(a ConstraintManifold)")
        if not isinstance(constraints, ConstraintSet):
            raise SystemFileError(f"{path}: `constraints` must be a ConstraintSet, got {type(constraints).__name__}")
        manifold = constraints.tighten(eta=eta, risk=risk)
    if "q0" not in namespace:
        raise SystemFileError(f"{path} defines no `q0` (a start inside the constraints, {manifold.nq} values)")
    options = namespace.get("layer_options", {})
    if not isinstance(options, dict):
        raise SystemFileError(f"{path}: `layer_options` must be a dict of SafetyLayer arguments, "
                              f"got {type(options).__name__}")
    plant = namespace.get("plant")
    if plant is not None and not callable(plant) and not isinstance(plant, Actuator):
        raise SystemFileError(f"{path}: `plant` must be a function plant(q, dq, u, dt, rng) -> (q, dq) or an "
                              f"actuator (ro.FirstOrderLag, ro.Delay), got {type(plant).__name__}")
    sizes = {"q0": manifold.nq, "dq0": manifold.nq, "x0": manifold.nx, "dx0": manifold.nx, "p0": manifold.np}
    values = {name: _vector(path, name, namespace.get(name), n) for name, n in sizes.items()}
    system = System(path, manifold, layer_options=dict(options), plant=plant,
                    tightened_in_file=namespace.get("manifold") is not None, **values)
    _check_start(system)
    return system


def _vector(path: Path, name: str, value, n: int) -> np.ndarray:
    if value is None:
        return np.zeros(n)
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SystemFileError(f"{path}: `{name}` is not a vector of numbers: {exc}") from exc
    if arr.size != n:
        raise SystemFileError(f"{path}: `{name}` has {arr.size} values, the constraints need {n}")
    if not np.isfinite(arr).all():
        raise SystemFileError(f"{path}: `{name}` contains NaN or inf")
    return arr


def _check_start(system: System) -> None:
    """The set has a point (a phase-1 NLP), and ``q0`` is in it: two faults, named apart."""
    m = system.manifold
    try:
        m.check_feasible(system.q0, system.x0, system.p0)
    except EmptySetError as exc:
        raise SystemFileError(f"{system.path}: {exc}") from exc
    rows = np.asarray(m.functions["constraint_rows"](system.q0, system.x0, system.p0, m.offsets)).ravel()
    outside = [f"{row.label} by {rows[i]:.3g}" for i, row in enumerate(m.rows) if row.has_slack and rows[i] > 0.0]
    if outside:
        raise SystemFileError(f"{system.path}: `q0` is outside the tightened set: {', '.join(outside)}")
