"""Evaluate a CasADi function on numpy arrays without converting through ``casadi.DM``.

Calling a :class:`casadi.Function` on numpy arrays converts every input to a ``DM`` and every
output back with ``numpy.array(dm)``, which in CasADi 3.8.2 goes element by element through a
Python list.  For the long outputs of a simulation chunk (18 x 5000 states) the conversion
costs about as much as the evaluation.  :class:`NumpyFunction` binds numpy buffers to the
function once (:meth:`casadi.Function.buffer`) and copies values in and out with numpy: the
same evaluation, so the same numbers bit for bit, at a fraction of the call overhead (for a
long fold of an 18-state function, about a tenth of the time of the plain call).  Each thread
gets its own buffers, and an unpickled object binds new ones.

Only functions whose inputs are all dense are accepted (a buffer holds the nonzeros of a
sparsity pattern; for a dense one they are the entries in column-major order); a sparse output
comes back dense, with zeros at its structural zeros.
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import (
    ConfigError,
    NumericalFailure,
    ShapeError,
    WMRTypeError,
)

__all__ = ["NumpyFunction"]


class NumpyFunction:
    """``f(*args) -> tuple of numpy arrays``, evaluated through :meth:`casadi.Function.buffer`.

    Parameters
    ----------
    function : casadi.Function
        Dense inputs; outputs of any sparsity (returned dense).

    Notes
    -----
    An input of shape ``(r, c)`` takes an array of that shape, or of shape ``(r*c,)`` when ``r``
    or ``c`` is 1 (a vector), or a scalar (repeated in every entry, as CasADi broadcasts it).
    Outputs come back as new arrays of shape ``(r, c)`` (what ``numpy.array`` of the ``DM``
    gives).
    """

    def __init__(self, function: ca.Function):
        if not isinstance(function, ca.Function):
            raise WMRTypeError(f"function: expected a casadi.Function, found "
                               f"{type(function).__name__}")
        f = function
        for i in range(f.n_in()):
            s = f.sparsity_in(i)
            if not s.is_dense():
                raise ConfigError(f"{f.name()} input {f.name_in(i)!r}: expected a dense "
                                  f"{s.size1()}x{s.size2()} pattern, found {s.nnz()} nonzeros")
        # where the nonzeros of a sparse output go in its dense column-major array
        self._scatter = [None if f.sparsity_out(i).is_dense()
                         else np.array(f.sparsity_out(i).find(), dtype=np.intp)
                         for i in range(f.n_out())]
        self.function = f
        self._shape_in = [f.size_in(i) for i in range(f.n_in())]
        self._shape_out = [f.size_out(i) for i in range(f.n_out())]
        self._local = threading.local()

    def _bound(self):
        """This thread's buffers, bound to the function on first use (each thread has its
        own, so that two threads never write into each other's inputs)."""
        state = getattr(self._local, "state", None)
        if state is None:
            f = self.function
            args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
            res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
            buffer, evaluate = f.buffer()
            for i, a in enumerate(args):
                buffer.set_arg(i, memoryview(a))
            for i, r in enumerate(res):
                buffer.set_res(i, memoryview(r))
            state = self._local.state = (args, res, buffer, evaluate)
        return state

    def __reduce__(self):
        # buffers are bound anew where it is unpickled
        return (NumpyFunction, (self.function,))

    def _put(self, buf: np.ndarray, i: int, value) -> None:
        a = np.asarray(value, dtype=float)
        r, c = self._shape_in[i]
        if a.size == 1:
            buf.fill(a.reshape(-1)[0])
        elif a.shape == (r, c):
            buf[:] = a.ravel(order="F")
        elif a.ndim == 1 and (r == 1 or c == 1) and a.size == r * c:
            buf[:] = a
        else:
            raise ShapeError(f"{self.function.name()} input {self.function.name_in(i)!r}: "
                             f"expected shape ({r}, {c}), found {a.shape}")

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        n_in = len(self._shape_in)
        if len(args) != n_in:
            raise ConfigError(f"{self.function.name()}: expected {n_in} inputs "
                              f"{self.function.name_in()}, found {len(args)}")
        bufs, results, buffer, evaluate = self._bound()
        for i, a in enumerate(args):
            self._put(bufs[i], i, a)
        evaluate()
        ret = buffer.ret()
        if ret != 0:
            raise NumericalFailure("evaluation_failed", f"{self.function.name()} returned "
                                   f"{ret} (nonzero: the evaluation failed)", where="evaluate")
        out = []
        for res, shape, where in zip(results, self._shape_out, self._scatter):
            if where is not None:  # structural zeros are zeros, as numpy.array(DM) gives them
                dense = np.zeros(shape[0] * shape[1])
                dense[where] = res
                res = dense
            out.append(np.array(res.reshape(shape, order="F")))
        return tuple(out)
