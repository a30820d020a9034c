"""The C export of the WMR: controller, observer, plant and closed-loop step (``wmr codegen``).

:func:`build_functions` assembles the CasADi functions that are exported to C (nominal
parameters and controller settings of a scenario baked in as numbers, CasADi's virtual machine,
``jit=False``), :func:`codegen_inputs` records what they are built from, and
:func:`verify_functions` compares the compiled code with the in-memory functions.  Writing them
as ``wmr.c`` / ``wmr.h`` / ``wmr.json`` with the C API description and the pure-C example,
building that example and timing the code is :mod:`wmr_symbolic.studies.c_folder`.

Exported functions (C name: inputs -> outputs, shapes in brackets)
-----------------------------------------------------------------
``wmr_controller_step``
    ``(meas[8], ref[6], W[10], eta[2], t) -> (tau[2], W_dot[10], eta_dot[2], u_r[2],
    d_hat[2], x[4])`` -- the whole controller of
    :class:`wmr_symbolic.robot.closedloop.WMRClosedLoop`
    (``meas = (x_M, y_M, θ, ẋ_M, ẏ_M, θ̇, φ̇_R, φ̇_L)``).
``wmr_policy``
    ``(x[4], W[10], omega) -> u_r[2]`` -- policy (19).
``wmr_critic_value``
    ``(x[4], W[10]) -> V`` -- critic V̂ = WᵀΦ(x).
``wmr_observer``
    ``(x[4], tau[2], eta[2], omega) -> (d_hat[2], eta_dot[2])`` -- observer (22).
``wmr_plant_rhs``
    ``(xp[5], tau[2], tau_d[2], slip_rate[3], slip_acc[3], p[10]) -> xp_dot[5]`` -- the plant,
    parameters as an input (``p`` last, :meth:`wmr_symbolic.robot.params.WMRParams.vector`).
``wmr_closed_loop_step``
    ``(z[18], t, dt, ref[6x3], slip_rate[3x3], slip_acc[3x3], tau_d[2x3]) -> (z_next[18],
    monitor[12])`` -- one classical RK4 step of plant + controller, ``z = (xp, W, eta, J)``
    and ``monitor = (tau, u_r, x, d_hat, det_kappa, omega)`` at the step start, exactly the
    formulation of ``WMRClosedLoop.fns.step``.

Signals of the closed-loop step
-------------------------------
The reference and the slip/disturbance signals are **inputs sampled at the three RK4 stage
times** ``t``, ``t + dt/2`` and ``t + dt`` (column ``j`` of each signal matrix is the signal at
stage time ``j``), not functions of ``t`` compiled into the code and not held constant over the
step.  A software-in-the-loop caller can thus feed any reference or disturbance (the example
computes the straight line of ``line_nominal`` in C), and the step reproduces the Python
fixed-step simulation, whose signals are functions of time evaluated at the stage times, to
rounding (holding the signals over a step would be a first-order hold error of order
``dt · |ṙef|`` per step, about 5e-4 m for the 0.5 m/s line).  A null pointer for a signal means
"all zero" (CasADi convention), so a nominal run passes ``NULL`` for ``slip_rate``,
``slip_acc`` and ``tau_d``.  The plant uses the scenario's true parameters
(``ScenarioConfig.plant_params``), the controller the nominal ones (equal for ``line_nominal``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import NumericalFailure, WMRInputError, WMRTypeError
from wmr_symbolic.engines import cverify

__all__ = ["BASENAME", "PREFIX", "COMMAND", "FUNCTION_NAMES", "SIGNAL_STAGES", "NZ", "N_MONITOR",
           "INPUT_RANGES", "FUNCTION_OPTIONS", "build_functions", "codegen_inputs",
           "verify_functions"]

#: Base name of the generated files (``wmr.c``, ``wmr.h``, ``wmr.json``).
BASENAME = "wmr"
#: Symbol prefix of every exported and internal C symbol.
PREFIX = "wmr_"
#: Command recorded in the generated headers.
COMMAND = "wmr codegen"
#: The exported functions, in file order.
FUNCTION_NAMES = ("wmr_controller_step", "wmr_policy", "wmr_critic_value", "wmr_observer",
                  "wmr_plant_rhs", "wmr_closed_loop_step")
#: Columns of the signal inputs of ``wmr_closed_loop_step``: signals at t, t + dt/2, t + dt.
SIGNAL_STAGES = 3
#: Size of the closed-loop state z = (xp 5, W 10, eta 2, J 1).
NZ = 18
#: Size of the monitor output (tau 2, u_r 2, x 4, d_hat 2, det_kappa 1, omega 1).
N_MONITOR = 12
#: Default scenario of ``wmr codegen`` and of the example.
DEFAULT_SCENARIO = "line_nominal"

_P_NOM = np.array([30.0, 1.0, 15.625, 0.1, 0.0025, 0.3, 0.75, 0.15, 1.0, 0.3])

#: Per-entry sampling ranges ``(low, high)`` of the verification inputs (one pair per row of the
#: input, or one pair for all rows).  They cover the robot near its reference, where the
#: controller operates: pose within ±0.05 m of the origin and heading within ±0.5 rad, the
#: reference point about L = 0.3 m ahead (0.3 ± 0.05 m, ±0.05 m), so that |e_p1 + L| >= ~0.1 m
#: keeps det κ ∝ e_p1 + L away from its singularity (uniform samples over all poses hit
#: |e_p1 + L| ~ 1e-5 and torques ~ 1e6 N m, a meaningless test); plant parameters ±20 % around
#: Table 1.
INPUT_RANGES = {
    "wmr_controller_step": {
        "meas": [(-0.05, 0.05), (-0.05, 0.05), (-0.5, 0.5), (-1.0, 1.0), (-1.0, 1.0), (-2.0, 2.0),
                 (-10.0, 10.0), (-10.0, 10.0)],
        "ref": [(0.25, 0.35), (-0.05, 0.05), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0)],
        "W": [(-2.0, 2.0)], "eta": [(-5.0, 5.0)], "t": [(0.0, 30.0)]},
    "wmr_policy": {"x": [(-0.2, 0.2), (-0.2, 0.2), (-2.0, 2.0), (-2.0, 2.0)],
                   "W": [(-2.0, 2.0)], "omega": [(-2.0, 2.0)]},
    "wmr_critic_value": {"x": [(-2.0, 2.0)], "W": [(-2.0, 2.0)]},
    "wmr_observer": {"x": [(-0.2, 0.2), (-0.2, 0.2), (-2.0, 2.0), (-2.0, 2.0)],
                     "tau": [(-20.0, 20.0)], "eta": [(-5.0, 5.0)], "omega": [(-2.0, 2.0)]},
    "wmr_plant_rhs": {"xp": [(-5.0, 5.0), (-5.0, 5.0), (-np.pi, np.pi), (-10.0, 10.0),
                             (-10.0, 10.0)],
                      "tau": [(-20.0, 20.0)], "tau_d": [(-2.0, 2.0)], "slip_rate": [(-0.1, 0.1)],
                      "slip_acc": [(-0.5, 0.5)],
                      "p": [(0.8 * v, 1.2 * v) for v in _P_NOM]},
    "wmr_closed_loop_step": {
        "z": [(-0.05, 0.05), (-0.05, 0.05), (-0.5, 0.5), (-5.0, 5.0), (-5.0, 5.0)] + [(-2.0, 2.0)] * 10
             + [(-5.0, 5.0)] * 2 + [(0.0, 10.0)],
        "t": [(0.0, 30.0)], "dt": [(0.0, 0.01)],
        "ref": [(0.25, 0.35), (-0.05, 0.05), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0)],
        "slip_rate": [(-0.05, 0.05)], "slip_acc": [(-0.2, 0.2)], "tau_d": [(-2.0, 2.0)]},
}


#: Options of every exported function: common-subexpression elimination (merges identical
#: subexpressions, so the values are bitwise those of the original graph; about 1/3 fewer
#: operations, e.g. 904 -> 596 for the controller step).
FUNCTION_OPTIONS = {"cse": True}


# ----------------------------------------------------------------------------------------------
# functions
# ----------------------------------------------------------------------------------------------

def _config(config):
    from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig
    if config is None:
        return BUILTIN[DEFAULT_SCENARIO]
    if not isinstance(config, ScenarioConfig):
        raise WMRTypeError(f"config: expected a ScenarioConfig or None, found "
                           f"{type(config).__name__}")
    return config


def export_loop(config):
    """The closed loop whose controller is exported: ``config`` (default ``line_nominal``), no JIT."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    return WMRClosedLoop(_config(config), jit=False)


def closed_loop_step_function(loop) -> ca.Function:
    """``wmr_closed_loop_step`` of a :class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop`.

    The right-hand side and the RK4 step are those of ``WMRClosedLoop._build`` with the signals
    ``(ref, slip_rate, slip_acc, tau_d)`` as inputs sampled at the stage times (see the module
    docstring) instead of expressions of ``t``.

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        Built with ``jit=False``.

    Returns
    -------
    casadi.Function
        ``(z, t, dt, ref, slip_rate, slip_acc, tau_d) -> (z_next, monitor)`` (SX).
    """
    rhs = loop.rhs_signals   # the simulator's own right-hand side, signals as inputs
    z = ca.SX.sym("z", NZ)
    t = ca.SX.sym("t")
    dt = ca.SX.sym("dt")
    S = SIGNAL_STAGES
    REF = ca.SX.sym("ref", 6, S)
    SR = ca.SX.sym("slip_rate", 3, S)
    SA = ca.SX.sym("slip_acc", 3, S)
    TD = ca.SX.sym("tau_d", 2, S)

    def sig(j):
        return REF[:, j], SR[:, j], SA[:, j], TD[:, j]

    k1, mon0 = rhs(z, t, *sig(0))
    k2, _ = rhs(z + dt / 2 * k1, t + dt / 2, *sig(1))
    k3, _ = rhs(z + dt / 2 * k2, t + dt / 2, *sig(1))
    k4, _ = rhs(z + dt * k3, t + dt, *sig(2))
    z_next = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("wmr_closed_loop_step", [z, t, dt, REF, SR, SA, TD], [z_next, mon0],
                       ["z", "t", "dt", "ref", "slip_rate", "slip_acc", "tau_d"],
                       ["z_next", "monitor"], dict(FUNCTION_OPTIONS))


def _rename(name, f):
    ins = f.sx_in()
    return ca.Function(name, ins, f.call(ins), f.name_in(), f.name_out(), dict(FUNCTION_OPTIONS))


def build_functions(*, config=None, loop=None) -> dict:
    """The CasADi functions exported to C, keyed by C name, in file order.

    Parameters
    ----------
    config : wmr_symbolic.robot.scenarios.ScenarioConfig, optional
        Scenario whose nominal parameters and controller settings are baked in (default
        ``line_nominal``).  Ignored if ``loop`` is given.
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop, optional
        An existing closed loop built with ``jit=False`` (saves the ~10 s build).

    Returns
    -------
    dict of str to casadi.Function
        ``{name: Function}`` for :data:`FUNCTION_NAMES` (SX functions, no JIT).
    """
    if loop is None:
        loop = export_loop(config)
    elif getattr(loop, "jit", False):
        raise WMRInputError("loop: expected a WMRClosedLoop built with jit=False, found jit=True")
    adp, obs, m = loop.adp, loop.observer, loop.model
    wn = obs.eta_rate.name_in()[3]
    xs = ca.SX.sym("x", 4)
    tau = ca.SX.sym("tau", 2)
    eta = ca.SX.sym("eta", 2)
    w = ca.SX.sym(wn, obs.eta_rate.size1_in(3))
    d_hat = obs.d_hat(xs, eta)
    observer = ca.Function("wmr_observer", [xs, tau, eta, w],
                           [d_hat, obs.eta_rate(xs, tau, eta, w)],
                           ["x", "tau", "eta", wn], ["d_hat", "eta_dot"], dict(FUNCTION_OPTIONS))
    out = {
        "wmr_controller_step": _rename("wmr_controller_step", loop.controller),
        "wmr_policy": _rename("wmr_policy", adp.policy),
        "wmr_critic_value": _rename("wmr_critic_value", adp.critic_value),
        "wmr_observer": observer,
        "wmr_plant_rhs": _rename("wmr_plant_rhs", m.plant_rhs),
        "wmr_closed_loop_step": closed_loop_step_function(loop),
    }
    return {k: out[k] for k in FUNCTION_NAMES}


def codegen_inputs(config) -> dict:
    """What the generated code is built from (recorded in the manifest and hashed).

    Parameters
    ----------
    config : wmr_symbolic.robot.scenarios.ScenarioConfig

    Returns
    -------
    dict
        ``scenario`` (name), ``nominal_params``, ``plant_params`` (dicts of numbers),
        ``controller`` (settings), ``signal_stages``, and the initial state / step of the
        scenario used by the example (``pose0``, ``wheel_speeds0``, ``W0``, ``d_hat0``, ``dt``,
        ``t_final``, ``reference``).
    """
    cfg = _config(config)
    d = cfg.to_dict()
    return {"scenario": cfg.name, "nominal_params": cfg.params.as_dict(),
            "plant_params": cfg.plant_params.as_dict(), "controller": d["controller"],
            "reference": d["reference"], "disturbance": d["disturbance"],
            "pose0": list(cfg.pose0), "wheel_speeds0": list(cfg.wheel_speeds0),
            "W0": list(cfg.W0), "d_hat0": list(cfg.d_hat0), "dt": cfg.dt,
            "t_final": cfg.t_final, "signal_stages": ["t", "t + dt/2", "t + dt"],
            "jit": False, "function_options": dict(FUNCTION_OPTIONS)}


# ----------------------------------------------------------------------------------------------
# verification
# ----------------------------------------------------------------------------------------------

def _sample(f, fname: str, n: int, rng) -> list[np.ndarray]:
    """Inputs of ``f`` for ``n`` samples side by side, per-row ranges of :data:`INPUT_RANGES`."""
    spec = INPUT_RANGES.get(fname, {})
    out = []
    for i in range(f.n_in()):
        r, c = f.size_in(i)
        rng_i = spec.get(f.name_in(i), [(-1.0, 1.0)])
        if len(rng_i) == 1:
            rng_i = rng_i * r
        if len(rng_i) != r:
            raise WMRInputError(f"INPUT_RANGES[{fname!r}][{f.name_in(i)!r}]: expected 1 or {r} "
                                f"pairs, found {len(rng_i)}")
        lo = np.array([a for a, _ in rng_i])[:, None]
        hi = np.array([b for _, b in rng_i])[:, None]
        out.append(lo + (hi - lo) * rng.uniform(size=(r, c * n)))
    return out


def verify_functions(so_path, functions, *, n_samples: int = 1000, seed: int = 0,
                     rtol: float = 1e-12, raise_on_failure: bool = True) -> dict:
    """Compare the compiled functions (``casadi.external``) with the in-memory ones.

    The comparison of :func:`wmr_symbolic.engines.cverify.compare_external` (the loop of
    ``verify_external``: same error definition ``|a - b| / max(1, |b|)``, I/O names, sparsity
    and type sizes checked), with the per-entry input ranges of :data:`INPUT_RANGES` (e.g. the
    plant parameters ±20 % around Table 1) and a stricter rule: a function passes only if its
    relative error is at most ``rtol`` **and** none of its in-memory outputs is non-finite.

    Parameters
    ----------
    so_path : path-like
        Shared object built from ``wmr.c``.
    functions : dict of str to casadi.Function
        From :func:`build_functions`.
    n_samples : int
        Random input sets per function.
    seed : int
        Seed of ``numpy.random.default_rng``.
    rtol : float
        Bound on the relative error.
    raise_on_failure : bool
        Raise :class:`~wmr_symbolic.core.errors.NumericalFailure` if a function fails.

    Returns
    -------
    dict
        ``{"passed", "rtol", "n_samples", "seed", "functions": {name: {"max_abs_error",
        "max_rel_error", "nonfinite_reference", "passed"}}}``.

    Raises
    ------
    wmr_symbolic.engines.codegen.CodegenError
        The library does not match the functions (type sizes, I/O names, sparsity).
    wmr_symbolic.core.errors.NumericalFailure
        ``cause="codegen_mismatch"``: some function fails (if ``raise_on_failure``).
    """
    errors = cverify.compare_external(so_path, functions, n_samples=n_samples, seed=seed,
                                      sampler=_sample, prefix=PREFIX)
    report = {"rtol": float(rtol), "n_samples": n_samples, "seed": seed, "functions": {}}
    failed = []
    for name, err in errors.items():
        ok = err["max_rel_error"] <= rtol and err["nonfinite_reference"] == 0
        report["functions"][name] = {**err, "passed": bool(ok)}
        if not ok:
            failed.append(f"{name} (max rel error {err['max_rel_error']:.3g}, "
                          f"{err['nonfinite_reference']} non-finite)")
    report["passed"] = not failed
    if failed and raise_on_failure:
        raise NumericalFailure("codegen_mismatch", "compiled WMR code differs from the "
                               f"in-memory functions by more than rtol = {rtol:g}: "
                               + ", ".join(failed), where="verify_functions")
    return report
