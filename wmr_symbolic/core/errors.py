"""Exception types of the toolkit.

Every error the toolkit raises on purpose is a :class:`WMRError`:

- bad input raises :class:`WMRInputError` (a :class:`ValueError`; its subclasses
  :class:`ShapeError`, :class:`ParameterError`, :class:`ConfigError`, and the unwritable output
  folder of :mod:`wmr_symbolic.core.artifacts`, ``OutputError``) or :class:`WMRTypeError` (a
  :class:`TypeError`), whose message names the quantity, what was expected and what was found;
- numerical failure during a computation (singular matrix, non-finite state, solver that did not
  converge) raises :class:`NumericalFailure`, which carries *when*, *where* and *why*;
- generated or compiled code that breaks its contract, or a compiler that fails, raises
  ``wmr_symbolic.engines.build.CodegenError`` (``CompileError``).

The ``wmr`` command reports a :class:`WMRError` as one line with exit code 2.  Any other
exception is a bug of the toolkit: the command shows its traceback and exits with code 1.
"""

from __future__ import annotations


class WMRError(Exception):
    """Base class of the toolkit's own errors (see the module docstring)."""


class WMRInputError(WMRError, ValueError):
    """A value given to the toolkit is not acceptable (base class of all input errors)."""


class ShapeError(WMRInputError):
    """An array does not have the expected shape."""


class ParameterError(WMRInputError):
    """A physical or design parameter violates its rule (e.g. a mass that is not > 0)."""


class ConfigError(WMRInputError):
    """A TOML configuration or specification file is malformed or has unknown keys."""


class WMRTypeError(WMRError, TypeError):
    """A value of the wrong type was given."""


class NumericalFailure(WMRError, RuntimeError):
    """A computation failed numerically.

    Parameters
    ----------
    cause : str
        Short machine-readable cause, e.g. ``"singular_kappa"``, ``"non_finite_state"``,
        ``"torque_bound"``, ``"solver_failed"``.
    message : str
        Human-readable explanation.
    time : float or None
        Simulation time [s] at which the failure was detected, if applicable.
    where : str or None
        Name of the component that failed (e.g. ``"plant"``, ``"nmpc"``).
    state : sequence of float or None
        The last finite state, if applicable.
    """

    def __init__(self, cause: str, message: str, *, time: float | None = None,
                 where: str | None = None, state=None):
        self.cause = cause
        self._message = message
        self.time = time
        self.where = where
        self.state = None if state is None else [float(s) for s in state]
        parts = [message]
        if where is not None:
            parts.append(f"in {where}")
        if time is not None:
            parts.append(f"at t = {time:.6g} s")
        super().__init__(f"{cause}: " + ", ".join(parts))

    def __reduce__(self):
        # keep cause, time, where and state across processes (parallel runs re-raise it)
        return (_rebuild_failure, (self.cause, self._message, self.time, self.where, self.state))


def _rebuild_failure(cause, message, time, where, state):
    return NumericalFailure(cause, message, time=time, where=where, state=state)
