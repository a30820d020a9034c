"""Critic bases Φ(x) for the ADP value-function approximation V̂(x) = Wᵀ Φ(x).

A basis is a column of monomials of the state ``x`` (CasADi ``SX``).  Monomials are identified
by their *index tuples* of 0-based Python indices into ``x``: ``(i, j)`` is ``x[i] x[j]``,
``(i,)`` is ``x[i]``, ``(0, 0, 1)`` is ``x[0]² x[1]``.  Their *labels* count the components
from 1, as the paper does (x = (x1, x2, ...)): ``(0, 0, 1)`` is labelled ``"x1^2*x2"``
(:func:`monomial_label`).  Within one degree they are ordered as
:func:`itertools.combinations_with_replacement` orders them, i.e. for degree 2::

    (0,0), (0,1), ..., (0,n-1), (1,1), (1,2), ..., (n-1,n-1)

Weight convention for quadratic forms
-------------------------------------
For a symmetric matrix ``P`` (n×n), the weights ``W`` with ``Wᵀ Φ(x) = xᵀ P x`` are

* ``W[(i,i)] = P_ii``            (diagonal monomial x_i²),
* ``W[(i,j)] = 2 P_ij``, i < j   (off-diagonal monomials carry twice the matrix entry),
* ``W[k] = 0`` for every monomial of degree ≠ 2.

:meth:`CriticBasis.weights_from_matrix` and :meth:`CriticBasis.matrix_from_weights` convert in
both directions.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_depends_only, check_real
from wmr_symbolic.core.errors import (
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)

__all__ = ["CriticBasis", "quadratic_basis", "polynomial_basis", "monomial_label"]


def monomial_label(index: tuple[int, ...]) -> str:
    """A readable label of a monomial index tuple, components counted from 1 as in the paper.

    Parameters
    ----------
    index : tuple of int
        0-based indices into ``x`` (module docstring), e.g. ``(0, 0, 1)``.

    Returns
    -------
    str
        ``"x1^2*x2"`` for ``(0, 0, 1)``; ``"1"`` for the empty tuple.
    """
    parts = []
    for i in sorted(set(index)):
        p = index.count(i)
        parts.append(f"x{i + 1}" if p == 1 else f"x{i + 1}^{p}")
    return "*".join(parts) if parts else "1"


@dataclass(frozen=True, kw_only=True, eq=False)
class CriticBasis:
    """A critic basis Φ(x) as a CasADi expression.

    Parameters
    ----------
    x : casadi.SX, shape (n, 1)
        Purely symbolic state column the basis is expressed in (units of the state).
    phi : casadi.SX, shape (N, 1)
        Basis functions Φ(x); may depend on ``x`` only.
    labels : tuple of str, length N
        One human-readable label per basis function.
    monomials : tuple of tuple of int, optional
        Index tuple of each basis function if the basis is made of monomials (see module
        docstring); required for :meth:`weights_from_matrix` / :meth:`matrix_from_weights`.

    Attributes
    ----------
    dphi_dx : casadi.SX, shape (N, n)
        Jacobian ∂Φ/∂x obtained by CasADi automatic differentiation.
    function : casadi.Function
        ``phi(x) -> phi``.
    """

    x: ca.SX
    phi: ca.SX
    labels: tuple[str, ...]
    monomials: tuple[tuple[int, ...], ...] | None = None
    dphi_dx: ca.SX = field(init=False, repr=False)
    function: ca.Function = field(init=False, repr=False)

    def __post_init__(self):
        if not isinstance(self.x, ca.SX) or not isinstance(self.phi, ca.SX):
            raise WMRTypeError(f"basis x, phi: expected casadi.SX, found "
                               f"{type(self.x).__name__}, {type(self.phi).__name__}")
        if self.x.size2() != 1 or self.x.size1() < 1 or not self.x.is_valid_input():
            raise ShapeError(f"basis x: expected a purely symbolic column (n, 1), found shape "
                             f"{self.x.shape}")
        if self.phi.size2() != 1 or self.phi.size1() < 1:
            raise ShapeError(f"basis phi: expected shape (N, 1), found {self.phi.shape}")
        check_depends_only(self.phi, [self.x], "basis phi", "x")
        labels = tuple(str(s) for s in self.labels)
        if len(labels) != self.phi.size1():
            raise ShapeError(f"basis labels: expected {self.phi.size1()} labels, found {len(labels)}")
        object.__setattr__(self, "labels", labels)
        if self.monomials is not None:
            mono = tuple(tuple(int(i) for i in m) for m in self.monomials)
            if len(mono) != self.phi.size1():
                raise ShapeError(f"basis monomials: expected {self.phi.size1()} index tuples, "
                                 f"found {len(mono)}")
            n = self.x.size1()
            if any(i < 0 or i >= n for m in mono for i in m):
                raise ParameterError(f"basis monomials: expected indices in [0, {n}), found {mono}")
            object.__setattr__(self, "monomials", mono)
        object.__setattr__(self, "dphi_dx", ca.jacobian(self.phi, self.x))
        object.__setattr__(self, "function",
                           ca.Function("phi", [self.x], [self.phi], ["x"], ["phi"]))

    @property
    def n(self) -> int:
        """State dimension n."""
        return self.x.size1()

    @property
    def size(self) -> int:
        """Number of basis functions N (= number of critic weights)."""
        return self.phi.size1()

    def _quadratic_index(self) -> dict[tuple[int, int], int]:
        if self.monomials is None:
            raise ParameterError("basis monomials: expected a monomial basis for the P <-> W "
                                 "conversion, found monomials=None")
        idx = {m: k for k, m in enumerate(self.monomials) if len(m) == 2}
        missing = [(i, j) for i in range(self.n) for j in range(i, self.n) if (i, j) not in idx]
        if missing:
            raise ParameterError(f"basis monomials: expected all quadratic monomials x_i x_j, "
                                 f"found {len(missing)} missing, e.g. {missing[0]}")
        return idx

    def weights_from_matrix(self, P) -> np.ndarray:
        """Weights W with Wᵀ Φ(x) = xᵀ P x.

        Parameters
        ----------
        P : array_like, shape (n, n)
            Symmetric matrix (units of V divided by units of x²).

        Returns
        -------
        numpy.ndarray, shape (N,)
            ``W[(i,i)] = P_ii``, ``W[(i,j)] = 2 P_ij`` (i < j), zero for other monomials.
        """
        P = as_array(P, "P", (self.n, self.n))
        if not np.allclose(P, P.T, rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(P).max()))):
            raise WMRInputError(f"P: expected a symmetric matrix, found max |P - P^T| = "
                                f"{float(np.abs(P - P.T).max()):.3g}")
        idx = self._quadratic_index()
        W = np.zeros(self.size)
        for (i, j), k in idx.items():
            W[k] = P[i, i] if i == j else P[i, j] + P[j, i]
        return W

    def matrix_from_weights(self, W, *, strict: bool = True) -> np.ndarray:
        """Symmetric P with xᵀ P x equal to the quadratic part of Wᵀ Φ(x).

        Parameters
        ----------
        W : array_like, shape (N,)
            Critic weights.
        strict : bool
            If true, raise :class:`~wmr_symbolic.core.errors.WMRInputError` when a weight of a
            non-quadratic monomial is non-zero (the value function is then not a quadratic form).

        Returns
        -------
        numpy.ndarray, shape (n, n)
        """
        W = as_array(W, "W", (self.size,))
        idx = self._quadratic_index()
        if strict:
            other = [k for k, m in enumerate(self.monomials) if len(m) != 2 and W[k] != 0.0]
            if other:
                raise WMRInputError(f"W: expected zero weights on non-quadratic monomials, found "
                                    f"W[{other[0]}] ({self.labels[other[0]]}) = {W[other[0]]:.6g}")
        P = np.zeros((self.n, self.n))
        for (i, j), k in idx.items():
            if i == j:
                P[i, i] = W[k]
            else:
                P[i, j] = P[j, i] = 0.5 * W[k]
        return P


def polynomial_basis(n: int, degrees=(2,), *, name: str = "x") -> CriticBasis:
    """Monomial basis of the given total degrees.

    Parameters
    ----------
    n : int
        State dimension (>= 1).
    degrees : sequence of int
        Total degrees to include (each >= 1, no repeats), in the given order; within one
        degree monomials follow :func:`itertools.combinations_with_replacement` order.
    name : str
        Name of the created CasADi symbol.

    Returns
    -------
    CriticBasis
        Basis with a fresh symbol ``x`` of shape (n, 1).
    """
    n = check_real(n, "n", positive=True, integer=True)
    try:
        degs = tuple(degrees)
    except TypeError as exc:
        raise WMRTypeError(f"degrees: expected a sequence of int, found {type(degrees).__name__}") from exc
    if not degs:
        raise ParameterError("degrees: expected at least one degree, found ()")
    degs = tuple(check_real(d, "degrees", positive=True, integer=True) for d in degs)
    if len(set(degs)) != len(degs):
        raise ParameterError(f"degrees: expected distinct degrees, found {degs}")
    x = ca.SX.sym(name, n)
    monomials = [m for d in degs for m in itertools.combinations_with_replacement(range(n), d)]
    terms = []
    for m in monomials:
        e = ca.SX(1)
        for i in m:
            e = e * x[i]
        terms.append(e)
    return CriticBasis(x=x, phi=ca.vertcat(*terms), labels=tuple(monomial_label(m) for m in monomials),
                       monomials=tuple(monomials))


def quadratic_basis(n: int, *, name: str = "x") -> CriticBasis:
    """All quadratic monomials x_i x_j (i <= j) of an n-vector: N = n(n+1)/2 functions.

    Ordering: (0,0), (0,1), ..., (0,n-1), (1,1), ..., (n-1,n-1); labelled ``x1^2``,
    ``x1*x2``, ..., ``xn^2`` (components counted from 1).  See the module docstring for
    the weight convention (off-diagonal weights carry 2 P_ij).
    """
    return polynomial_basis(n, (2,), name=name)
