"""Control-affine systems ẋ = f(x, w) + g(x, w) u as CasADi SX expressions (not WMR-specific).

:class:`ControlAffineSystem` is the system the online ADP engine
(:class:`wmr_symbolic.engines.adp.OnlineADP`) and the disturbance observer
(:mod:`wmr_symbolic.engines.observer`) take: a purely symbolic state ``x``, the drift ``f`` and
the input matrix ``g``, and an optional measured exogenous signal ``w``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import check_depends_only
from wmr_symbolic.core.errors import ParameterError, ShapeError, WMRInputError, WMRTypeError

__all__ = ["ControlAffineSystem"]


def _is_symbolic_column(v) -> bool:
    return isinstance(v, ca.SX) and v.size2() == 1 and v.is_valid_input()


@dataclass(frozen=True, kw_only=True, eq=False)
class ControlAffineSystem:
    """Control-affine system ẋ = f(x, w) + g(x, w) u (symbolic, CasADi SX).

    Parameters
    ----------
    x : casadi.SX, shape (n, 1)
        Purely symbolic state.
    f : casadi.SX, shape (n, 1)
        Drift f(x, w) [units of x per second].
    g : casadi.SX, shape (n, m)
        Input matrix g(x, w) [units of x per second per unit of u].
    w : casadi.SX, shape (k, 1), optional
        Purely symbolic exogenous signal the dynamics depend on (e.g. a measured yaw rate);
        ``None`` (default) means k = 0.
    w_name : str
        Name used for ``w`` in the ``name_in`` of every generated ``casadi.Function``
        (e.g. ``"omega"`` for the WMR, see ``docs/design.md``).

    Raises
    ------
    ShapeError, WMRInputError, WMRTypeError
        If a shape is wrong, a symbol is not purely symbolic, or f/g depend on anything
        other than x and w.
    """

    x: ca.SX
    f: ca.SX
    g: ca.SX
    w: ca.SX | None = None
    w_name: str = "w"

    def __post_init__(self):
        for nm in ("x", "f", "g"):
            val = getattr(self, nm)
            if isinstance(val, (ca.MX, ca.DM)) or not isinstance(val, ca.SX):
                if nm != "x" and isinstance(val, (ca.DM, np.ndarray, list, float, int)):
                    object.__setattr__(self, nm, ca.SX(ca.DM(val)))
                else:
                    raise WMRTypeError(f"system {nm}: expected casadi.SX, found {type(val).__name__}")
        w = ca.SX(0, 1) if self.w is None else self.w
        if not isinstance(w, ca.SX):
            raise WMRTypeError(f"system w: expected casadi.SX or None, found {type(w).__name__}")
        object.__setattr__(self, "w", w)
        if not _is_symbolic_column(self.x) or self.x.size1() < 1:
            raise ShapeError(f"system x: expected a purely symbolic column (n, 1), found shape "
                             f"{self.x.shape}")
        if w.size1() > 0 and not _is_symbolic_column(w):
            raise ShapeError(f"system w: expected a purely symbolic column (k, 1), found shape "
                             f"{w.shape}")
        if w.size1() > 0 and w.size2() != 1:
            raise ShapeError(f"system w: expected shape (k, 1), found {w.shape}")
        n = self.x.size1()
        if self.f.shape != (n, 1):
            raise ShapeError(f"system f: expected shape ({n}, 1), found {self.f.shape}")
        if self.g.size1() != n or self.g.size2() < 1:
            raise ShapeError(f"system g: expected shape ({n}, m) with m >= 1, found {self.g.shape}")
        xs = ca.symvar(self.x)
        for s in ca.symvar(w):
            if any(ca.is_equal(s, a) for a in xs):
                raise WMRInputError(f"system w: expected symbols distinct from x, found {s} in both")
        check_depends_only(self.f, [self.x, w], "system f", "x and w")
        check_depends_only(self.g, [self.x, w], "system g", "x and w")
        if not isinstance(self.w_name, str) or not self.w_name.isidentifier() or self.w_name in (
                "x", "W", "t", "u", "u_r", "eta", "d_hat", "dt"):
            raise ParameterError(f"system w_name: expected an identifier not already used as an "
                                 f"I/O name, found {self.w_name!r}")

    @property
    def n(self) -> int:
        """State dimension n."""
        return self.x.size1()

    @property
    def m(self) -> int:
        """Input dimension m."""
        return self.g.size2()

    @property
    def k(self) -> int:
        """Exogenous-signal dimension k (may be 0)."""
        return self.w.size1()
