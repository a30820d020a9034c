"""Validation helpers: one shape checker and a few value checkers.

Every message says the quantity, what was expected and what was found, in the style
``"Q: expected shape (4, 4), found (3, 3)"``.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from numbers import Real

import numpy as np

from wmr_symbolic.core.errors import (
    ConfigError,
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)


def as_array(value, name: str, shape: tuple[int, ...] | None = None, *,
             finite: bool = True) -> np.ndarray:
    """Convert ``value`` to a float array and check its shape and finiteness.

    Parameters
    ----------
    value : array_like
        The value to check.
    name : str
        Name of the quantity, used in error messages.
    shape : tuple of int, optional
        Expected shape; ``-1`` in an entry accepts any length along that axis.
        A 1-D expected shape ``(n,)`` also accepts column ``(n, 1)`` and row ``(1, n)`` input,
        which is flattened.
    finite : bool
        Require all entries finite.

    Returns
    -------
    numpy.ndarray
        A float64 copy with the expected shape.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise WMRTypeError(f"{name}: expected a numeric array, found {type(value).__name__}") from exc
    if shape is not None:
        if len(shape) == 1 and arr.ndim == 2 and 1 in arr.shape and arr.size == (
                shape[0] if shape[0] >= 0 else arr.size):
            arr = arr.reshape(-1)
        if arr.ndim != len(shape) or any(e >= 0 and e != f for e, f in zip(shape, arr.shape)):
            exp = "(" + ", ".join("n" if e < 0 else str(e) for e in shape) + ("," if len(shape) == 1 else "") + ")"
            raise ShapeError(f"{name}: expected shape {exp}, found {tuple(arr.shape)}")
    if finite and not np.all(np.isfinite(arr)):
        raise WMRInputError(f"{name}: expected finite values, found {arr.ravel()[~np.isfinite(arr.ravel())][:3].tolist()}")
    return arr


def check_spd(value, name: str, n: int, *, rtol: float = 1e-10) -> np.ndarray:
    """Check that ``value`` is a symmetric positive definite ``(n, n)`` matrix."""
    arr = as_array(value, name, (n, n))
    if not np.allclose(arr, arr.T, rtol=rtol, atol=rtol * max(1.0, float(np.abs(arr).max()))):
        raise WMRInputError(f"{name}: expected a symmetric matrix, found max |A - A^T| = "
                            f"{float(np.abs(arr - arr.T).max()):.3g}")
    eig = np.linalg.eigvalsh(0.5 * (arr + arr.T))
    if eig.min() <= 0:
        raise WMRInputError(f"{name}: expected a positive definite matrix, found smallest eigenvalue "
                            f"{eig.min():.6g}")
    return arr


def check_real(value, name: str, *, positive: bool = False, nonnegative: bool = False,
               integer: bool = False) -> float:
    """Check a real scalar (finite, optionally > 0, >= 0 or integral) and return it as float/int."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise WMRTypeError(f"{name}: expected a real number, found {type(value).__name__} {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{name}: expected a finite number, found {value!r}")
    if positive and not x > 0:
        raise ParameterError(f"{name}: expected a value > 0, found {value!r}")
    if nonnegative and not x >= 0:
        raise ParameterError(f"{name}: expected a value >= 0, found {value!r}")
    if integer:
        if x != int(x):
            raise ParameterError(f"{name}: expected an integer, found {value!r}")
        return int(x)
    return x


def check_depends_only(expr, allowed, what: str, allowed_names: str) -> None:
    """Check that a CasADi SX expression depends only on the given symbols.

    Parameters
    ----------
    expr : casadi.SX
        The expression.
    allowed : list of casadi.SX
        Purely symbolic SX vectors that ``expr`` may contain.
    what, allowed_names : str
        Names of the expression and of the allowed symbols, used in the message.

    Raises
    ------
    WMRInputError
        If ``expr`` contains a free symbol that is not in ``allowed``.
    """
    import casadi as ca
    allowed_syms = [s for a in allowed for s in ca.symvar(a)]
    for s in ca.symvar(expr):
        if not any(ca.is_equal(s, a) for a in allowed_syms):
            raise WMRInputError(f"{what}: expected to depend only on {allowed_names}, found free "
                                f"symbol {s}")


def check_keys(table, allowed: Iterable[str], where: str, *, what: str = "key") -> Mapping:
    """Check that a mapping (a TOML table, keyword arguments) has only known keys.

    One message shape for every unknown-key error of the toolkit::

        <where>: unknown key(s) 'radious'; did you mean 'radius'?; expected some of a, b, c

    Parameters
    ----------
    table : Mapping
        The mapping to check.
    allowed : iterable of str
        The keys it may have.
    where : str
        Where the mapping comes from (``"my_run.toml: [controller]"``), for the message.
    what : str
        What a key is called in the message (``"key"``, ``"section"``, ``"parameter key"``).

    Returns
    -------
    Mapping
        ``table`` itself.

    Raises
    ------
    ConfigError
        ``table`` is not a mapping, or has a key that is not in ``allowed``; the message names the
        unknown keys, the nearest known key of each (when one is close) and the known keys.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, found {type(table).__name__}")
    allowed = sorted(set(allowed))
    unknown = sorted(set(table) - set(allowed), key=str)
    if unknown:
        near = [m for k in unknown for m in difflib.get_close_matches(str(k), allowed, n=1)]
        hint = f"; did you mean {', '.join(map(repr, near))}?" if near else ""
        raise ConfigError(f"{where}: unknown {what}(s) {', '.join(map(repr, unknown))}{hint}; "
                          f"expected some of {', '.join(allowed)}")
    return table
