"""Calling a CasADi Function without per-call allocation: arrays bound once through ``Function.buffer()``.

A Python ``Function.__call__`` converts every argument and result (tens of
microseconds); a bound buffer only triggers the evaluation (well under one).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .errors import InvalidParameterError


class BoundFunction:
    """A Function with numpy arrays bound to each input and output once (``Function.buffer``)."""

    def __init__(self, fn: ca.Function, inputs: dict[str, np.ndarray]):
        self._buffer, self.trigger = fn.buffer()
        self.out: dict[str, np.ndarray] = {}
        # The buffer holds raw pointers: keep every bound array alive with it.
        self._inputs = [inputs[fn.name_in(i)] for i in range(fn.n_in())]
        for i in range(fn.n_in()):
            array = self._inputs[i]
            if array.size != fn.nnz_in(i):
                raise InvalidParameterError(f"input {fn.name_in(i)!r} of {fn.name()} needs {fn.nnz_in(i)} values")
            self._buffer.set_arg(i, memoryview(array))
        for i in range(fn.n_out()):
            array = np.zeros(fn.nnz_out(i))
            self.out[fn.name_out(i)] = array
            self._buffer.set_res(i, memoryview(array))
