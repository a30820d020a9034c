"""The real-time iteration as one CasADi Function: a sample that can be compiled and folded.

:class:`~wmr_symbolic.engines.rti.RealTimeNMPC` runs a sample as a few calls from Python (the
compiled linearisation, HPIPM through ``casadi.conic``, small update Functions).  Here the
whole sample of the same real-time iteration is **one** ``casadi.Function``::

    rti_sample(z, x, w) -> (u, z_next, status)

so that it can be code-generated, compiled, mapped over runs and folded over a closed loop
(:mod:`wmr_symbolic.robot.nmpc_loop`) without returning to Python between samples.

What a sample does
------------------
``z`` is the iterate to linearise at, ``[x_0, u_0, ..., u_{N-1}, x_N]`` (the previous
sample's plan already shifted, or an initial guess), ``x`` the measured state and ``w`` the
exogenous input per interval (``N * nw``, interval by interval).  The sample

1. linearises at ``z`` with the Gauss-Newton stage of :mod:`wmr_symbolic.engines.gauss_newton`
   (the same stage Function as ``RealTimeNMPC``, mapped over the horizon);
2. solves the QP of ``RealTimeNMPC`` (the same ``H``, ``g``, ``A_k``, ``B_k``, defects and the
   same fixed ``dx_0 = x - xbar_0``) **without its bounds**, exactly, by the Riccati recursion
   of the equality-constrained problem (backward: value function; forward: the step);
3. applies ``u_0 = ubar_0 + du_0``, forms the new iterate ``(x, z[n:] + dz[n:])`` (``x_0 = x``
   exactly, as ``RealTimeNMPC`` does) and, with ``iterations_per_sample > 1``, repeats 1-3 at
   the new iterate;
4. returns ``u_0``, the new iterate **shifted** by one interval (the next sample's ``z``; the
   last node and control repeated, as ``RealTimeNMPC`` shifts) and a status code.

Bounds, and why this is not a wrong answer
------------------------------------------
A convex QP whose unconstrained minimiser satisfies the bounds has that minimiser as its
solution: then the Riccati step *is* the QP's solution, the one HPIPM converges to (to its
tolerance).  Where the new iterate violates a bound (``x_lb``/``x_ub`` on ``x_1..x_N``,
``u_lb``/``u_ub`` on the controls, as in
:func:`~wmr_symbolic.engines.discretisation.decision_bounds`), the QP with bounds has another
solution, which this function does not compute: it returns the status ``"bound_active"`` and
the caller must treat the sample as failed.  Non-finite QP data (the linearisation, the
defects or the measured state; ``RealTimeNMPC`` does not solve such a QP either) give
``"qp_non_finite_data"``, a non-finite step of finite data ``"qp_non_finite_step"``,
a step with ``max |dz| >= qp_inf / 2`` ``"qp_step_at_artificial_bound"`` (the rule
``RealTimeNMPC`` applies to HPIPM's artificial bounds ``+-qp_inf``).  On any failure the
returned control and iterate are those of the shifted previous plan, the iterate
``RealTimeNMPC`` keeps after a failed sample (its first control, and the plan shifted).

The codes are :data:`RTI_STATUS` (index = code).  ``tests/test_rti_compiled.py`` checks the
controls against ``RealTimeNMPC`` (HPIPM) on the WMR receding-horizon problem, and that a
sample whose plan crosses a state bound reports ``"bound_active"``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import ParameterError, WMRTypeError
from wmr_symbolic.engines.build import compile_function
from wmr_symbolic.engines.discretisation import Discretisation, decision_bounds, positive_integer
from wmr_symbolic.engines.gauss_newton import (
    check_stage,
    gauss_newton_stage_with_length,
    stage_at_length,
)
from wmr_symbolic.engines.interval import interval_function, ocp_weights, symbol_type
from wmr_symbolic.engines.lqr import check_dynamics
from wmr_symbolic.engines.nmpc import NMPCSettings
from wmr_symbolic.engines.rti import RTISettings

__all__ = ["RTI_STATUS", "SAMPLE_FLAGS", "CompiledRTISettings", "CompiledRTI"]

#: Status codes of :attr:`CompiledRTI.sample` (``status`` output = index).
RTI_STATUS: tuple[str, ...] = ("qp_solved", "qp_non_finite_step", "qp_step_at_artificial_bound",
                               "bound_active", "qp_non_finite_data")

#: Compiler flags of a compiled sample (as the Gauss-Newton stage: -O1).
SAMPLE_FLAGS = ("-O1",)


@dataclass(frozen=True, kw_only=True)
class CompiledRTISettings(Discretisation):
    """Settings of :class:`CompiledRTI` (validated at construction).

    The discretisation fields (``horizon``, ``intervals``, ``substeps``, bounds) are those of
    :class:`~wmr_symbolic.engines.discretisation.Discretisation`; :meth:`from_rti` copies
    them and the fields below from the settings of a ``RealTimeNMPC``.

    Attributes
    ----------
    qp_inf : float
        A step with ``max |dz| >= qp_inf / 2`` is a failure (``RealTimeNMPC``'s rule for
        HPIPM's artificial bounds; default ``1e4`` as there).
    iterations_per_sample : int
        Gauss-Newton steps (QPs) per sample; 1 is the real-time iteration.
    """

    qp_inf: float = 1e4
    iterations_per_sample: int = 1

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "qp_inf", check_real(self.qp_inf, "qp_inf", positive=True))
        object.__setattr__(self, "iterations_per_sample",
                           positive_integer(self.iterations_per_sample, "iterations_per_sample"))

    @classmethod
    def from_rti(cls, settings) -> "CompiledRTISettings":
        """The settings of the same iteration as ``RealTimeNMPC(settings=settings)``.

        Parameters
        ----------
        settings : RTISettings or NMPCSettings
            Discretisation, ``qp_inf`` and ``iterations_per_sample`` are copied (an
            ``NMPCSettings`` gets the ``RTISettings`` defaults for the last two).
        """
        if isinstance(settings, NMPCSettings):
            settings = RTISettings.from_nmpc(settings)
        if not isinstance(settings, RTISettings):
            raise WMRTypeError("settings: expected RTISettings or NMPCSettings, found "
                               f"{type(settings).__name__}")
        names = [f.name for f in fields(Discretisation)] + ["qp_inf", "iterations_per_sample"]
        return cls(**{nm: getattr(settings, nm) for nm in names})


def _riccati_stages(n: int, m: int) -> tuple:
    """The two stage functions of the Riccati solve (SX, common subexpressions merged).

    ``riccati_backward(P, p, A, B, H, g, d) -> (P_prev, p_prev, K, kff)``: one step of the
    backward recursion from the cost-to-go ``1/2 dx^T P dx + p^T dx`` of stage ``k + 1`` to that
    of stage ``k`` with the feedback ``du = K dx + kff``; ``riccati_forward(dx, K, kff, A, B, d)
    -> (dx_next, dxu)``: one step of the forward pass, ``dxu = [dx; du]``.
    """
    P, p = ca.SX.sym("P", n, n), ca.SX.sym("p", n)
    A, B, H = ca.SX.sym("A", n, n), ca.SX.sym("B", n, m), ca.SX.sym("H", n + m, n + m)
    g, d = ca.SX.sym("g", n + m), ca.SX.sym("d", n)
    Q, S, R = H[:n, :n], H[n:, :n], H[n:, n:]
    PB, PA = ca.mtimes(P, B), ca.mtimes(P, A)
    v = ca.mtimes(P, d) + p
    Rt = R + ca.mtimes(B.T, PB)
    St = S + ca.mtimes(B.T, PA)
    Qt = Q + ca.mtimes(A.T, PA)
    rt = g[n:] + ca.mtimes(B.T, v)
    qt = g[:n] + ca.mtimes(A.T, v)
    sol = ca.solve(Rt, ca.horzcat(St, rt))
    K, kff = -sol[:, :n], -sol[:, n]
    P_prev = Qt + ca.mtimes(St.T, K)
    P_prev = 0.5 * (P_prev + P_prev.T)
    p_prev = qt + ca.mtimes(St.T, kff)
    opts = {"cse": True}
    backward = ca.Function("riccati_backward", [P, p, A, B, H, g, d], [P_prev, p_prev, K, kff],
                           ["P", "p", "A", "B", "H", "g", "d"], ["P_prev", "p_prev", "K", "kff"],
                           opts)
    dx = ca.SX.sym("dx", n)
    Ks, ks = ca.SX.sym("K", m, n), ca.SX.sym("kff", m)
    du = ca.mtimes(Ks, dx) + ks
    forward = ca.Function("riccati_forward", [dx, Ks, ks, A, B, d],
                          [ca.mtimes(A, dx) + ca.mtimes(B, du) + d, ca.vertcat(dx, du)],
                          ["dx", "K", "kff", "A", "B", "d"], ["dx_next", "dxu"], opts)
    return backward, forward


def _riccati_function(n: int, m: int, N: int, P2: np.ndarray) -> ca.Function:
    """``riccati(A, B, H, g, d, gN, dx0) -> dz``: the equality-constrained QP, solved exactly.

    ``min sum_k 1/2 [dx;du]^T H_k [dx;du] + g_k^T [dx;du] + 1/2 dx_N^T P2 dx_N + gN^T dx_N``
    s.t. ``dx_{k+1} = A_k dx_k + B_k du_k + d_k`` and ``dx_0`` given.  Inputs are the blocks
    side by side (``A`` (n, nN), ``B`` (n, mN), ``H`` (n+m, (n+m)N), ``g`` (n+m, N), ``d``
    (n, N)); ``dz`` is ``[dx_0, du_0, ..., du_{N-1}, dx_N]``.

    An MX graph of two folded stage functions (:func:`_riccati_stages`: the backward
    recursion over the stages in reverse order, then the forward pass), so that its C holds
    each stage once: the same operations as the recursion written out over the ``N`` stages,
    in a fraction of the code (the compile time of the NMPC loops).
    """
    A = ca.MX.sym("A", n, n * N)
    B = ca.MX.sym("B", n, m * N)
    H = ca.MX.sym("H", n + m, (n + m) * N)
    g = ca.MX.sym("g", n + m, N)
    d = ca.MX.sym("d", n, N)
    gN = ca.MX.sym("gN", n)
    dx0 = ca.MX.sym("dx0", n)
    backward, forward = _riccati_stages(n, m)

    def stages(M, w):            # the column blocks of width w, last stage first
        return ca.horzcat(*[M[:, k * w:(k + 1) * w] for k in reversed(range(N))])

    back = backward.mapaccum("riccati_backward_pass", N, [0, 1], [0, 1])
    _, _, Kr, kr = back(ca.DM(P2), gN, stages(A, n), stages(B, m), stages(H, n + m),
                        stages(g, 1), stages(d, 1))
    K = ca.horzcat(*[Kr[:, (N - 1 - k) * n:(N - k) * n] for k in range(N)])   # stage order
    kff = ca.horzcat(*[kr[:, N - 1 - k] for k in range(N)])
    fwd = forward.mapaccum("riccati_forward_pass", N, [0], [0])
    dxs, dxu = fwd(dx0, K, kff, A, B, d)
    dz = ca.vertcat(ca.vec(dxu), dxs[:, -1])
    return ca.Function("rti_riccati", [A, B, H, g, d, gN, dx0], [dz],
                       ["A", "B", "H", "g", "d", "gN", "dx0"], ["dz"])


class CompiledRTI:
    """The real-time iteration of :class:`~wmr_symbolic.engines.rti.RealTimeNMPC` as one
    Function per sample (see the module docstring).

    Parameters
    ----------
    F : casadi.Function
        Dynamics ``(x, u[, w]) -> xdot`` (see :mod:`wmr_symbolic.engines.lqr`); SX-callable.
    Q : array_like, shape (n, n)
        Running state weight (SPD).
    R : array_like, shape (m, m)
        Running control weight (SPD).
    settings : CompiledRTISettings, RTISettings or NMPCSettings
        The latter two are converted with :meth:`CompiledRTISettings.from_rti`.
    P_terminal : array_like, shape (n, n), optional
        Terminal weight (symmetric PSD); zero if omitted.

    Attributes
    ----------
    sample : casadi.Function
        ``rti_sample(z (nz), x (n), w (N nw)) -> (u (m), z_next (nz), status (1))``, an MX
        Function of calls to the SX Gauss-Newton stage and the SX Riccati solve (not compiled:
        :meth:`compiled` compiles it alone; a closed loop embeds it in its own library).
    nz : int
        ``N (n + m) + n``.
    """

    def __init__(self, *, F, Q, R, settings, P_terminal=None):
        if isinstance(settings, (RTISettings, NMPCSettings)):
            settings = CompiledRTISettings.from_rti(settings)
        if not isinstance(settings, CompiledRTISettings):
            raise WMRTypeError("settings: expected CompiledRTISettings, RTISettings or "
                               f"NMPCSettings, found {type(settings).__name__}")
        self.settings = settings
        self.dyn = check_dynamics(F)
        n, m, nw, N = self.dyn.nx, self.dyn.nu, self.dyn.nw, settings.intervals
        self.Q, self.R, self.P = ocp_weights(Q, R, P_terminal, n, m)
        settings.check_bound_lengths(nx=n, nu=m)
        self.nz = N * (n + m) + n
        if symbol_type(self.dyn) is not ca.SX:
            raise WMRTypeError("F: expected dynamics callable with SX symbols (the sample is "
                               "generated as C), found MX-only dynamics")
        stage_h = gauss_newton_stage_with_length(self.dyn, self.Q, self.R, dt=settings.dt,
                                                 substeps=settings.substeps)
        check_stage(stage_at_length(stage_h, settings.dt),
                    interval_function(self.dyn, self.Q, self.R, settings.dt, settings.substeps),
                    n, m, nw)
        self.stage_function = stage_h
        self._riccati = _riccati_function(n, m, N, 2 * self.P)
        self.lb, self.ub = decision_bounds(settings, nx=n, nu=m)
        self.sample = self._sample_function()

    # -- construction --------------------------------------------------------------------------
    def _step(self, z, x, wv):
        """One Gauss-Newton step at ``z`` from ``x``: ``(z_new, code)`` (MX)."""
        n, m, nw, N = self.dyn.nx, self.dyn.nu, self.dyn.nw, self.settings.intervals
        k = n + m
        XU = ca.reshape(z[:N * k], k, N)
        Xk, Uk = XU[:n, :], XU[n:, :]
        xN = z[N * k:]
        Xnext = ca.horzcat(XU[:n, 1:], xN) if N > 1 else xN
        W = ca.reshape(wv, nw, N)
        xf, A, B, H, g, _ = self.stage_function.map(N)(Xk, Uk, W,
                                                        ca.DM.ones(1, N) * self.settings.dt)
        gN = 2 * ca.mtimes(ca.DM(self.P), xN)
        d, dx0 = xf - Xnext, x - z[:n]
        dz = self._riccati(A, B, H, g, d, gN, dx0)
        z_new = ca.vertcat(x, z[n:] + dz[n:])
        big = ca.mmax(ca.fabs(dz))
        # fmax (so mmax) drops a NaN, a sum keeps it; NaN < inf is false
        finite = ca.sum1(ca.fabs(dz)) < np.inf
        data = sum(ca.sum1(ca.sum2(ca.fabs(v))) for v in (A, B, H, g, d, dx0)) < np.inf
        code = ca.if_else(data, ca.if_else(finite, ca.if_else(
            big >= 0.5 * self.settings.qp_inf, 2, 0), 1), 4)
        lo, hi = np.where(np.isfinite(self.lb))[0], np.where(np.isfinite(self.ub))[0]
        viol = []
        if lo.size:
            viol.append(ca.mmax(ca.DM(self.lb[lo]) - z_new[lo.tolist()]) > 0)
        if hi.size:
            viol.append(ca.mmax(z_new[hi.tolist()] - ca.DM(self.ub[hi])) > 0)
        if viol:
            active = viol[0] if len(viol) == 1 else ca.logic_or(viol[0], viol[1])
            code = ca.if_else(ca.logic_and(code == 0, active), 3, code)
        return z_new, code

    def _shift(self, z):
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        k = n + m
        return ca.vertcat(z[k:N * k], z[N * k:], z[(N - 1) * k + n:N * k], z[N * k:])

    def _sample_function(self) -> ca.Function:
        n, m, nw, N = self.dyn.nx, self.dyn.nu, self.dyn.nw, self.settings.intervals
        z, x, wv = ca.MX.sym("z", self.nz), ca.MX.sym("x", n), ca.MX.sym("w", N * nw)
        zi, code = z, ca.MX(0)
        for _ in range(self.settings.iterations_per_sample):
            zn, c = self._step(zi, x, wv)
            code = ca.if_else(code == 0, c, code)
            zi = zn
        ok = code == 0
        z_out = ca.if_else(ok, zi, z)       # a failed sample keeps the iterate it started from
        u = z_out[n:n + m]
        return ca.Function("rti_sample", [z, x, wv], [u, self._shift(z_out), code],
                           ["z", "x", "w"], ["u", "z_next", "status"])

    # -- use -----------------------------------------------------------------------------------
    def compiled(self, *, build_cache=None) -> ca.Function:
        """:attr:`sample` compiled to C (:data:`SAMPLE_FLAGS`), through ``build_cache``
        (:func:`~wmr_symbolic.engines.build.compile_function`)."""
        return compile_function(self.sample, name="wmr_rti_sample", flags=SAMPLE_FLAGS,
                                build_cache=build_cache)

    def iterate(self, *, x, u) -> np.ndarray:
        """The iterate ``z`` (nz,) of node states ``x`` (N+1, n) and controls ``u`` (N, m),
        the layout of ``RealTimeNMPC.initialize``."""
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        x = as_array(x, "x", (N + 1, n))
        u = as_array(u, "u", (N, m))
        return np.concatenate([np.hstack([x[:N], u]).reshape(-1), x[N]])

    def w_vector(self, w) -> np.ndarray:
        """The ``w`` input (N nw,) of a constant exogenous input ``w`` (nw,)."""
        w = as_array(w, "w", (self.dyn.nw,))
        return np.tile(w, self.settings.intervals)

    @staticmethod
    def status_name(code) -> str:
        """The name in :data:`RTI_STATUS` of a ``status`` output."""
        c = int(round(float(code)))
        if not 0 <= c < len(RTI_STATUS):
            raise ParameterError(f"code: expected 0..{len(RTI_STATUS) - 1}, found {code!r}")
        return RTI_STATUS[c]
