"""Excitation diagnostics of a saved online-ADP run (post hoc, no extra ODE state).

:func:`excitation_diagnostics` evaluates a saved run post hoc (no extra ODE state), all samples at
once with ``Function.map``: λ_min of the information along the trajectory
∫₀ᵗ σ̂σ̂ᵀ/(1 + σ̂ᵀσ̂)² dτ, with extrapolation λ_min(Σ_i ω_iω_iᵀ/ρ_i²) at every sample, and the
relative weight error ‖W(t) − W_ref‖/‖W_ref‖.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array
from wmr_symbolic.core.errors import NumericalFailure, ShapeError, WMRInputError, WMRTypeError
from wmr_symbolic.engines.adp import OnlineADP

__all__ = ["ExcitationDiagnostics", "excitation_diagnostics"]


@dataclass(frozen=True, kw_only=True, eq=False)
class ExcitationDiagnostics:
    """Excitation diagnostics of one ADP run (from :func:`excitation_diagnostics`).

    Attributes
    ----------
    t : numpy.ndarray, shape (K,)
        Sample times [s].
    trajectory_min_eig : numpy.ndarray, shape (K,)
        λ_min of the information matrix along the trajectory,
        I(t) = ∫₀ᵗ σ̂σ̂ᵀ/(1 + σ̂ᵀσ̂)² dτ (σ̂ of (18) at the samples, trapezoidal rule) [units of
        σ̂² · s]; 0 at t = 0.  It stops growing when the run stops exciting the critic.
    extrapolation_min_eig : numpy.ndarray, shape (K,) or None
        λ_min of Σ_i ω_iω_iᵀ/ρ_i² over the extrapolation states at each sample (the rank
        condition of the extrapolated law); None when extrapolation is off.
    weight_error : numpy.ndarray, shape (K,) or None
        ‖W(t) − W_ref‖₂ / ‖W_ref‖₂; None without ``W_ref``.

    Both information matrices are positive semidefinite by construction; eigenvalues below 0 from
    rounding are reported as 0.
    """

    t: np.ndarray
    trajectory_min_eig: np.ndarray
    extrapolation_min_eig: np.ndarray | None = None
    weight_error: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays that are present, by attribute name (for NPZ/JSON files)."""
        out = {"t": self.t, "trajectory_min_eig": self.trajectory_min_eig}
        for nm in ("extrapolation_min_eig", "weight_error"):
            if getattr(self, nm) is not None:
                out[nm] = getattr(self, nm)
        return out


def _mapped_matrices(fn: ca.Function, X, Wt, wv) -> np.ndarray:
    """Evaluate an ``(x, W, w) -> (N×N)`` Function on K samples at once: (K, N, N)."""
    K = X.shape[1]
    out = np.array(fn.map(K)(X, Wt, wv))             # (N, N·K), sample j in columns jN..jN+N-1
    N = out.shape[0]
    return out.reshape(N, K, N).transpose(1, 0, 2)


def excitation_diagnostics(adp: OnlineADP, *, t, x, W, w=None, W_ref=None) -> ExcitationDiagnostics:
    """Excitation diagnostics of a saved ADP trajectory (post hoc; no extra ODE state).

    Parameters
    ----------
    adp : OnlineADP
        The engine of the run (its σ̂ and extrapolation states are used).
    t : array_like, shape (K,)
        Sample times [s], non-decreasing, K >= 1.
    x : array_like, shape (K, n)
        State samples.
    W : array_like, shape (K, N)
        Critic weight samples.
    w : array_like, shape (k,) or (K, k), optional
        Exogenous signal at the samples (constant or one row per sample); default zeros.
    W_ref : array_like, shape (N,), optional
        Reference weights (e.g. the exact or LQR weights), not all zero.

    Returns
    -------
    ExcitationDiagnostics

    Notes
    -----
    All samples are evaluated at once by ``Function.map`` (no Python loop over samples), and the
    eigenvalues by one batched ``numpy.linalg.eigvalsh``.
    """
    if not isinstance(adp, OnlineADP):
        raise WMRTypeError(f"adp: expected OnlineADP, found {type(adp).__name__}")
    t = as_array(t, "t", (-1,))
    K = t.size
    if K < 1:
        raise ShapeError("t: expected shape (K,) with K >= 1, found (0,)")
    if np.any(np.diff(t) < 0):
        raise WMRInputError("t: expected non-decreasing sample times, found a decrease")
    x = as_array(x, "x", (K, adp.n)) if adp.n > 1 or np.ndim(x) == 2 else as_array(
        x, "x", (K,)).reshape(K, 1)
    W = as_array(W, "W", (K, adp.N)) if adp.N > 1 or np.ndim(W) == 2 else as_array(
        W, "W", (K,)).reshape(K, 1)
    wn = adp.system.w_name
    if w is None:
        wv = np.zeros((adp.k, K))
    else:
        wa = np.asarray(w, dtype=float)
        if wa.ndim == 2 and wa.shape[0] == K and not (wa.shape == (1, adp.k) and K != 1):
            wv = as_array(wa, wn, (K, adp.k)).T
        else:
            wv = np.repeat(as_array(wa, wn, (adp.k,)).reshape(adp.k, 1), K, axis=1)
    X, Wt = x.T, W.T
    M = _mapped_matrices(adp.trajectory_information, X, Wt, wv)
    dts = np.diff(t)[:, None, None]
    info = np.concatenate([np.zeros((1,) + M.shape[1:]),
                           np.cumsum(0.5 * (M[1:] + M[:-1]) * dts, axis=0)], axis=0)
    lam_traj = np.maximum(np.linalg.eigvalsh(info)[:, 0], 0.0)
    lam_ext = None
    if adp.extrapolation_information is not None:
        Me = _mapped_matrices(adp.extrapolation_information, X, Wt, wv)
        lam_ext = np.maximum(np.linalg.eigvalsh(Me)[:, 0], 0.0)
    err = None
    if W_ref is not None:
        W_ref = as_array(W_ref, "W_ref", (adp.N,))
        nref = float(np.linalg.norm(W_ref))
        if nref == 0.0:
            raise WMRInputError("W_ref: expected a non-zero reference (relative error), found "
                                "all zeros")
        err = np.linalg.norm(W - W_ref, axis=1) / nref
    for nm, arr in (("trajectory_min_eig", lam_traj), ("extrapolation_min_eig", lam_ext)):
        if arr is not None and not np.all(np.isfinite(arr)):
            raise NumericalFailure("non_finite_diagnostic", f"{nm} is not finite",
                                   where="adp.excitation_diagnostics")
    for arr in (t, lam_traj, lam_ext, err):
        if arr is not None:
            arr.setflags(write=False)
    return ExcitationDiagnostics(t=t, trajectory_min_eig=lam_traj, extrapolation_min_eig=lam_ext,
                                 weight_error=err)
