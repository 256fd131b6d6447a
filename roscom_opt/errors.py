"""Typed exceptions of roscom_opt.

Errors caused by a bad value derive from ``ValueError`` so that generic
callers can catch them the usual way; every message names the constraint,
argument or file at fault, and shows numbers as the user wrote them
(:func:`shown`).
"""
import numpy as np


def shown(value) -> str:
    """``value`` for a message: numpy scalars and 0-d arrays as the plain number, arrays as lists.

    ``repr`` would print ``array(1.5)`` or ``np.float64(1.5)`` where the user passed ``1.5``.
    """
    if isinstance(value, (np.ndarray, np.generic)):
        return repr(value.item() if np.ndim(value) == 0 else np.asarray(value).tolist())
    return repr(value)


class RoscomError(Exception):
    """Base class of every error raised by roscom_opt."""


class InvalidParameterError(RoscomError, ValueError):
    """A numeric argument (eta, std, gain, dt, ...) is outside its domain."""


class ConstraintDefinitionError(RoscomError, ValueError):
    """A constraint expression is malformed: not scalar, unknown symbols, duplicate name."""


class EmptyBandError(RoscomError, ValueError):
    """An equality tolerance is too small for its noise: no policy can meet eta.

    ``min_tolerance`` is the smallest tolerance for the measure asked for;
    ``min_tolerances`` maps every risk measure to its own, so one error answers
    which tolerance each would accept.
    """

    def __init__(self, message: str, constraint: str, min_tolerance: float,
                 min_tolerances: dict[str, float] | None = None):
        super().__init__(message)
        self.constraint = constraint
        self.min_tolerance = min_tolerance
        self.min_tolerances = dict(min_tolerances or {})


class ActionError(RoscomError, ValueError):
    """An action has the wrong size or contains NaN/inf."""


class StateError(RoscomError, ValueError):
    """A state, measurement or parameter passed to the layer has the wrong size or is not finite."""


class SystemFileError(InvalidParameterError):
    """A system file (``roscom verify --constraints``, ``roscom codegen``) is missing a part or has a bad one."""


class StartOutsideError(StateError):
    """An episode starts outside the tightened set and the layer was asked to be strict.

    ``excess`` maps each violated row's label to how far past its bound it starts.
    """

    def __init__(self, message: str, excess: dict[str, float]):
        super().__init__(message)
        self.excess = dict(excess)


class StartOutsideWarning(RuntimeWarning):
    """An episode starts outside the tightened set; error correction will bring it back."""


class DefaultOptionsWarning(UserWarning):
    """A run used defaults for options its input did not give (a system file without ``layer_options``)."""


class PlantMismatchWarning(RuntimeWarning):
    """The measured state departs from the map's prediction by more than the declared plant explains."""


class QPSolverError(RoscomError, RuntimeError):
    """The QP projection could not be set up or solved and no fallback was allowed."""


class CodegenError(RoscomError, RuntimeError):
    """C code could not be generated, compiled or loaded."""


class CompilerNotFoundError(CodegenError):
    """No C compiler was found on PATH (or named by $CC)."""


class UnsafePathError(RoscomError, ValueError):
    """A generated file name would escape the output directory."""


class InsufficientSamplesError(RoscomError, ValueError):
    """A noise estimate was asked for before it had enough samples and no prior was given."""


class CheckpointError(RoscomError, RuntimeError):
    """A run folder cannot be resumed: its checkpoint is missing, corrupted or truncated, or disagrees
    with the run's other files."""


class KinematicsError(RoscomError, ValueError):
    """A URDF or a chain request is unusable: missing file, unknown link, unsupported joint."""


class MissingDependencyError(RoscomError, ImportError):
    """An optional feature was asked for whose package is not installed; the message names the extra."""


class EmptySetError(RoscomError, ValueError):
    """The tightened set has no point: its rows contradict each other (not merely a start outside them).

    ``excess`` maps each row that stays positive at the best point found to how far it misses there;
    ``point`` is that point (``q``).
    """

    def __init__(self, message: str, excess: dict[str, float], point=None):
        super().__init__(message)
        self.excess = dict(excess)
        self.point = point


class InfeasibleError(RoscomError, RuntimeError):
    """A strict layer met an empty set at run time, or was given offsets that empty it."""


class InfeasibleWarning(RuntimeWarning):
    """Rows in conflict have missed their targets for several steps in a row: the set is empty here."""
