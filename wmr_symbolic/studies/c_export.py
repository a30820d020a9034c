"""The C export of the WMR: controller, observer, plant and closed-loop step (``wmr codegen``).

:func:`build_functions` assembles the CasADi functions that are exported to C (nominal
parameters and controller settings of a scenario baked in as numbers, CasADi's virtual machine,
``jit=False``) and :func:`verify_functions` compares the compiled code with the in-memory
functions.  Writing them as ``wmr.c`` / ``wmr.h`` / ``wmr.json`` with the C API description and
the pure-C example (and recording what they are built from) is
:mod:`wmr_symbolic.studies.c_folder`, the guarded entry point's settings, Python reference and C
test driver :mod:`wmr_symbolic.studies.c_guard`, timing the code
:mod:`wmr_symbolic.studies.bench_c`.

Exported functions (C name: inputs -> outputs, shapes in brackets)
-----------------------------------------------------------------
``wmr_controller_step``
    ``(meas[8], ref[6], W[N], eta[2], t) -> (tau[2], W_dot[N], eta_dot[2], u_r[2],
    d_hat[2], x[4])`` -- the whole controller of
    :class:`wmr_symbolic.robot.closedloop.WMRClosedLoop`
    (``meas = (x_M, y_M, θ, ẋ_M, ẏ_M, θ̇, φ̇_R, φ̇_L)``).
``wmr_critic_step`` (only with ``controller.critic_interval`` = k > 1, also per variant)
    ``(meas[8], ref[6], W[N], eta[2], h) -> W_next[N]`` -- the multi-rate critic update
    (``WMRClosedLoop.critic_step``): one Euler step of length ``h = k·dt`` of the critic's law
    from the sample's measurement.  The application calls it at the samples j = 0, k, 2k, ...
    *before* that sample's controller step (or guarded call), which then holds W
    (``W_dot = 0``, ``W_next = W``): the simulated loop's order.
``wmr_policy``
    ``(x[4], W[N], omega) -> u_r[2]`` -- policy (19).
``wmr_critic_value``
    ``(x[4], W[N]) -> V`` -- critic V̂ = WᵀΦ(x).
``wmr_observer``
    ``(x[4], tau[2], eta[2], omega) -> (d_hat[2], eta_dot[2])`` -- observer (22).
``wmr_plant_rhs``
    ``(xp[5], tau[2], tau_d[2], slip_rate[3], slip_acc[3], p[10]) -> xp_dot[5]`` -- the plant,
    parameters as an input (``p`` last, :meth:`wmr_symbolic.robot.params.WMRParams.vector`).
``wmr_closed_loop_step``
    ``(z[N+8], t, dt, ref[6x3], slip_rate[3x3], slip_acc[3x3], tau_d[2x3]) -> (z_next[N+8],
    monitor[12])`` -- one classical RK4 step of plant + controller, ``z = (xp, W, eta, J)``
    and ``monitor = (tau, u_r, x, d_hat, det_kappa, omega)`` at the step start, exactly the
    formulation of ``WMRClosedLoop.fns.step``.
``wmr_controller_update``
    ``(meas[8], ref[6], W[N], eta[2], t, dt, tau_bound) -> (tau[2], W_next[N], eta_next[2],
    tau_raw[2], det_kappa)`` -- one controller sample without checks
    (:func:`controller_update_function`): the torque of ``wmr_controller_step`` saturated to
    ``±tau_bound``, the controller state
    advanced by one explicit Euler step of length ``dt`` with the observer fed the *applied*
    (saturated) torque, the unsaturated torque and det κ.  The guarded C entry point
    ``wmr_controller_guarded`` (``wmr_guard.c``, :mod:`wmr_symbolic.studies.c_guard`) wraps it.

N is the number of critic weights of the configuration's basis (``controller.critic``: 10 for
the quadratic basis of the ``paper`` and ``learned`` presets, 65 for ``designed``); ``wmr.json``
records every size.

Controller variants
-------------------
``build_functions(variants={"learned": cfg})`` also exports the controller of a second
configuration, with a fixed symbol prefix per variant (:data:`VARIANT_PREFIXES`:
``wmr_learned_``): ``wmr_learned_controller_step`` and ``wmr_learned_controller_update`` (and the
guarded ``wmr_learned_controller_guarded``), same signatures, the variant's own nominal
parameters and controller settings baked in.  The primary configuration is the ``paper`` one
(prefix ``wmr_``).

Fewer operations
----------------
The controller functions (:data:`REWRITTEN`, the hot path of an embedded controller) are
rewritten with :func:`wmr_symbolic.engines.sxrewrite.fewer_operations` before generation (510 ->
332 instructions for ``wmr_controller_step`` of ``line_nominal``); their values equal the
simulator's controller to rounding (a few 1e-13 relative on the sampling ranges below, the size
of the rounding error of the simulator's graph itself against a 40-digit evaluation; see
``tests/test_wmr_codegen.py``).  The other functions are the
simulator's functions as they are (bitwise equal in memory).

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

from wmr_symbolic.core.errors import WMRInputError, WMRTypeError
from wmr_symbolic.engines import build, codegen, sxrewrite
from wmr_symbolic.robot import plant
from wmr_symbolic.robot.params import WMRParams

__all__ = ["BASENAME", "PREFIX", "COMMAND", "FUNCTION_NAMES", "SIGNAL_STAGES", "N_MONITOR",
           "INPUT_RANGES", "FUNCTION_OPTIONS", "VARIANT_PREFIXES", "VARIANT_FUNCTIONS",
           "REWRITTEN", "export_config", "export_loop", "function_names", "variant_configs",
           "variant_loops", "default_variants", "controller_update_function", "looped_form",
           "looped_controller_function", "build_functions", "critic_step_names",
           "rewritten", "verify_functions", "signals_function", "CodegenCheckFailure",
           "check_round_trip", "EXAMPLE_PREFIX", "EXAMPLE_BASENAME"]

#: Base name of the generated files (``wmr.c``, ``wmr.h``, ``wmr.json``).
BASENAME = "wmr"
#: Symbol prefix of every exported and internal C symbol.
PREFIX = "wmr_"
#: Command recorded in the generated headers.
COMMAND = "wmr codegen"
#: The exported functions of the primary (``paper``) configuration, in file order.
FUNCTION_NAMES = ("wmr_controller_step", "wmr_policy", "wmr_critic_value", "wmr_observer",
                  "wmr_plant_rhs", "wmr_closed_loop_step", "wmr_controller_update")
#: Fixed symbol prefix of each controller configuration: ``paper`` is the primary one (all
#: functions), the others export :data:`VARIANT_FUNCTIONS` only.
VARIANT_PREFIXES = {"paper": "wmr_", "learned": "wmr_learned_", "designed": "wmr_designed_"}
#: What a further variant exports (after its prefix), in file order.
VARIANT_FUNCTIONS = ("controller_step", "controller_update")
#: Functions (after the prefix) rewritten with
#: :func:`wmr_symbolic.engines.sxrewrite.fewer_operations`.
REWRITTEN = ("controller_step", "controller_update")
#: Columns of the signal inputs of ``wmr_closed_loop_step``: signals at t, t + dt/2, t + dt.
SIGNAL_STAGES = 3
#: Size of the monitor output (tau 2, u_r 2, x 4, d_hat 2, det_kappa 1, omega 1).
N_MONITOR = plant.N_MONITOR
#: Default scenario of ``wmr codegen`` and of the example.
DEFAULT_SCENARIO = "line_nominal"
#: Symbol prefix of the example's own generated file ``example/signals.c`` (its scenario
#: signals, :func:`signals_function`); not part of ``wmr.c``.
EXAMPLE_PREFIX = "wmr_example_"
#: Base name of the example's generated signal file (``example/signals.c``, ``signals.h``).
EXAMPLE_BASENAME = "signals"

_P_NOM = WMRParams().vector()   # Table 1

#: Per-entry sampling ranges ``(low, high)`` of the verification inputs (one pair per row of the
#: input, or one pair for all rows, or a function of the number of rows giving the pairs: the
#: closed-loop state ``z``, whose size follows the critic's basis); a variant's functions use the
#: ranges of the ``wmr_`` function of the same name.  They cover the robot near its reference, where the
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
    "wmr_controller_update": {
        "meas": [(-0.05, 0.05), (-0.05, 0.05), (-0.5, 0.5), (-1.0, 1.0), (-1.0, 1.0), (-2.0, 2.0),
                 (-10.0, 10.0), (-10.0, 10.0)],
        "ref": [(0.25, 0.35), (-0.05, 0.05), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0)],
        "W": [(-2.0, 2.0)], "eta": [(-5.0, 5.0)], "t": [(0.0, 30.0)], "dt": [(0.0, 0.01)],
        "tau_bound": [(1.0, 200.0)]},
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
    "wmr_example_signals": {"t": [(0.0, 60.0)]},
    "wmr_critic_step": {
        "meas": [(-0.05, 0.05), (-0.05, 0.05), (-0.5, 0.5), (-1.0, 1.0), (-1.0, 1.0), (-2.0, 2.0),
                 (-10.0, 10.0), (-10.0, 10.0)],
        "ref": [(0.25, 0.35), (-0.05, 0.05), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0)],
        "W": [(-2.0, 2.0)], "eta": [(-5.0, 5.0)], "h": [(0.0, 0.1)]},
    "wmr_closed_loop_step": {
        "z": lambda nz: ([(-0.05, 0.05), (-0.05, 0.05), (-0.5, 0.5), (-5.0, 5.0), (-5.0, 5.0)]
                         + [(-2.0, 2.0)] * (nz - 8) + [(-5.0, 5.0)] * 2 + [(0.0, 10.0)]),
        "t": [(0.0, 30.0)], "dt": [(0.0, 0.01)],
        "ref": [(0.25, 0.35), (-0.05, 0.05), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0)],
        "slip_rate": [(-0.05, 0.05)], "slip_acc": [(-0.2, 0.2)], "tau_d": [(-2.0, 2.0)]},
}


#: Options of every exported function: common-subexpression elimination (merges identical
#: subexpressions, so the values are bitwise those of the original graph; about 1/3 fewer
#: operations, e.g. 778 -> 510 for the controller step).
FUNCTION_OPTIONS = {"cse": True}


# ----------------------------------------------------------------------------------------------
# functions
# ----------------------------------------------------------------------------------------------

def export_config(config):
    """The scenario of the export: ``config`` (type checked), default ``line_nominal``."""
    from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig
    if config is None:
        return BUILTIN[DEFAULT_SCENARIO]
    if not isinstance(config, ScenarioConfig):
        raise WMRTypeError(f"config: expected a ScenarioConfig or None, found "
                           f"{type(config).__name__}")
    return config


def default_variants(config=None) -> dict:
    """The variants ``wmr codegen`` exports besides the ``paper`` controller.

    Every controller preset of :data:`wmr_symbolic.robot.scenarios.PRESETS` other than
    ``paper`` applied to ``config`` (default ``line_nominal``): ``{"learned": cfg_learned}``.
    """
    from wmr_symbolic.robot.scenarios import PRESETS, with_preset
    cfg = with_preset(export_config(config), "paper")
    return {name: with_preset(cfg, name) for name in PRESETS if name != "paper"}


def export_loop(config):
    """The closed loop whose controller is exported: ``config`` (default ``line_nominal``), no JIT."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    return WMRClosedLoop(export_config(config), jit=False)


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
    z = ca.SX.sym("z", loop.layout.nz)   # (xp 5, W N, eta 2, J 1), N of the critic's basis
    t = ca.SX.sym("t")
    dt = ca.SX.sym("dt")
    S = SIGNAL_STAGES
    REF = ca.SX.sym("ref", 6, S)
    SR = ca.SX.sym("slip_rate", 3, S)
    SA = ca.SX.sym("slip_acc", 3, S)
    TD = ca.SX.sym("tau_d", 2, S)

    def sig(j):
        return REF[:, j], SR[:, j], SA[:, j], TD[:, j]

    from wmr_symbolic.engines.integrate import rk4_step
    z_next, (mon0,) = rk4_step(rhs, z, dt, t=t, stage_args=(sig(0), sig(1), sig(2)))
    return ca.Function("wmr_closed_loop_step", [z, t, dt, REF, SR, SA, TD], [z_next, mon0],
                       ["z", "t", "dt", "ref", "slip_rate", "slip_acc", "tau_d"],
                       ["z_next", "monitor"], dict(FUNCTION_OPTIONS))


def signals_function(loop, *, name: str = EXAMPLE_PREFIX + "signals") -> ca.Function:
    """The scenario's signals at one time, for the example: ``(t) -> (ref, slip_rate,
    slip_acc, tau_d)``.

    The simulator's own signal function (``WMRClosedLoop.fns.signals``: the configured
    reference and disturbance as expressions of ``t``), renamed, so that the C example feeds
    ``wmr_closed_loop_step`` exactly what the Python simulation feeds its step, for any
    reference (line, circle, switch) and disturbance of the configuration.  Every output is
    dense (structural zeros written as zeros), so that a caller's buffers are filled entirely.

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        Built with ``jit=False``.
    name : str
        Function name (the C name).

    Returns
    -------
    casadi.Function
        ``t [s] -> (ref (6): (x_T, y_T, ẋ_T, ẏ_T, ẍ_T, ÿ_T) [m, m/s, m/s²], slip_rate (3)
        [m/s], slip_acc (3) [m/s²], tau_d (2) [N m])`` (SX).
    """
    sig = loop.fns.signals
    if list(sig.name_in()) != ["t"] or list(sig.name_out()) != ["ref", "slip_rate", "slip_acc",
                                                               "tau_d"]:
        raise codegen.CodegenError(f"{name}: expected the loop's signals (t) -> (ref, slip_rate, "
                                   f"slip_acc, tau_d), found {list(sig.name_in())} -> "
                                   f"{list(sig.name_out())}")
    ins = sig.sx_in()
    # dense outputs: a structural zero (the acceleration of a line, a nominal run's slip)
    # would leave its entry of the caller's buffer unwritten
    return ca.Function(name, ins, [ca.densify(o) for o in sig.call(ins)], sig.name_in(),
                       sig.name_out(), dict(FUNCTION_OPTIONS))


def _rename(name, f):
    ins = f.sx_in()
    return ca.Function(name, ins, f.call(ins), f.name_in(), f.name_out(), dict(FUNCTION_OPTIONS))


def function_names(variants=()) -> tuple:
    """C names of the exported functions in file order: :data:`FUNCTION_NAMES`, then those of
    each variant (``<prefix>`` + :data:`VARIANT_FUNCTIONS`) in the order given.

    Parameters
    ----------
    variants : iterable of str
        Variant names (keys of :data:`VARIANT_PREFIXES` other than ``"paper"``).
    """
    out = list(FUNCTION_NAMES)
    for name in variants:
        out += [_variant_prefix(name) + f for f in VARIANT_FUNCTIONS]
    return tuple(out)


def _variant_prefix(name) -> str:
    if not isinstance(name, str) or name not in VARIANT_PREFIXES or name == "paper":
        extra = sorted(set(VARIANT_PREFIXES) - {"paper"})
        raise WMRInputError(f"variants: expected names from {extra} (fixed symbol prefixes; "
                            f"'paper' is the primary config), found {name!r}")
    return VARIANT_PREFIXES[name]


def _canonical(fname: str) -> str:
    """The ``wmr_`` name of a variant's function (``wmr_learned_controller_step`` ->
    ``wmr_controller_step``), for its sampling ranges."""
    for vname, prefix in VARIANT_PREFIXES.items():
        if vname != "paper" and fname.startswith(prefix):
            return PREFIX + fname[len(prefix):]
    return fname


def controller_update_function(loop, *, name: str = "wmr_controller_update",
                               controller=None) -> ca.Function:
    """One controller sample with saturation and an Euler state update (no checks).

    Built from the loop's controller ``(meas, ref, <states>, t) -> (tau, <state>_dot, ..., x)``
    (states: the inputs ``s`` with an output ``s_dot``, ``W`` and ``eta`` for the paper's
    controller):

    * ``tau = min(max(tau_raw, −tau_bound), tau_bound)`` per entry, ``tau_raw`` the controller's
      torque;
    * ``s_next = s + dt · s_dot`` for every state; for the observer state the rate is that of
      the **applied** torque, ``eta_dot + (∂eta_dot/∂tau) (tau − tau_raw)`` (the observer rate is
      affine in the torque with a slope that depends on ``x`` only, checked here; the critic
      rate ``W_dot`` takes the policy's ``u_r``, not the applied torque, so it stays as it is);
    * ``det_kappa`` of the error state ``x`` with the nominal parameters.

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        Built with ``jit=False``.
    name : str
        Function name (the C name).
    controller : casadi.Function, optional
        The controller to wrap instead of ``loop.controller``, with the same signature (the
        looped form of :func:`looped_controller_function`).

    Returns
    -------
    casadi.Function
        ``(meas, ref, <states>, t, dt, tau_bound) -> (tau, <state>_next ..., tau_raw,
        det_kappa)`` (SX; MX around an MX ``controller``, which it calls).

    Raises
    ------
    wmr_symbolic.engines.build.CodegenError
        The controller does not have the expected inputs/outputs, or its observer rate is not
        affine in the torque with a slope that depends on the error state only.
    """
    ctrl, obs = loop.controller if controller is None else controller, loop.observer
    names_in, names_out = list(ctrl.name_in()), list(ctrl.name_out())
    missing = [n for n in ("meas", "ref", "t") if n not in names_in] + [
        n for n in ("tau", "x") if n not in names_out]
    if missing:
        raise codegen.CodegenError(f"{name}: expected controller inputs meas, ref, t and outputs "
                                   f"tau, x, found inputs {names_in} and outputs {names_out}")
    states = [n for n in names_in if n + "_dot" in names_out]
    sym = ca.MX.sym if ctrl.is_a("MXFunction") else ca.SX.sym
    syms = {n: sym(n, ctrl.sparsity_in(i)) for i, n in enumerate(names_in)}
    dt, bound = sym("dt"), sym("tau_bound")
    res = dict(zip(names_out, ctrl.call([syms[n] for n in names_in])))
    tau_raw = res["tau"]
    tau = plant.saturate(tau_raw, bound)   # the simulated actuator's expression
    xs = ca.SX.sym("x", obs.eta_rate.sparsity_in(0))
    ts = ca.SX.sym("tau", obs.eta_rate.sparsity_in(1))
    es = ca.SX.sym("eta", obs.eta_rate.sparsity_in(2))
    ws = ca.SX.sym("w", obs.eta_rate.sparsity_in(3))
    slope = ca.jacobian(obs.eta_rate(xs, ts, es, ws), ts)
    if ca.depends_on(slope, ca.vertcat(ts, es, ws)):
        raise codegen.CodegenError(f"{name}: expected the observer rate to be affine in the "
                                   f"torque with a slope depending on x only, found a slope "
                                   f"depending on tau, eta or w")
    slope_x = ca.Function("slope", [xs], [slope])(res["x"])
    outs, out_names = [tau], ["tau"]
    for n in states:
        rate = res[n + "_dot"]
        if n == "eta":
            rate = rate + ca.mtimes(slope_x, tau - tau_raw)
        outs.append(syms[n] + dt * rate)
        out_names.append(n + "_next")
    p_nom = ca.DM(loop.config.params.vector())
    outs += [tau_raw, loop.model.det_kappa(res["x"], p_nom)]
    out_names += ["tau_raw", "det_kappa"]
    return ca.Function(name, [syms[n] for n in names_in] + [dt, bound], outs,
                       names_in + ["dt", "tau_bound"], out_names, dict(FUNCTION_OPTIONS))


def _variant_loop(name, value):
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import ScenarioConfig
    if isinstance(value, ScenarioConfig):
        return WMRClosedLoop(value, jit=False)
    if isinstance(value, WMRClosedLoop):
        if value.jit:
            raise WMRInputError(f"variants[{name!r}]: expected a WMRClosedLoop built with "
                                f"jit=False, found jit=True")
        return value
    raise WMRTypeError(f"variants[{name!r}]: expected a ScenarioConfig or WMRClosedLoop, found "
                       f"{type(value).__name__}")


def variant_configs(variants) -> dict:
    """``{name: ScenarioConfig}`` of the variants (names and types checked, nothing built)."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import ScenarioConfig
    if variants is None:
        return {}
    if not isinstance(variants, dict):
        raise WMRTypeError(f"variants: expected a dict {{name: ScenarioConfig}} or None, found "
                           f"{type(variants).__name__}")
    out = {}
    for name, value in variants.items():
        _variant_prefix(name)
        if isinstance(value, WMRClosedLoop):
            value = value.config
        if not isinstance(value, ScenarioConfig):
            raise WMRTypeError(f"variants[{name!r}]: expected a ScenarioConfig or WMRClosedLoop, "
                               f"found {type(value).__name__}")
        out[name] = value
    return out


def variant_loops(variants) -> dict:
    """``{name: WMRClosedLoop}`` (``jit=False``) of the variants, names checked, order kept.

    Parameters
    ----------
    variants : mapping of str to ScenarioConfig or WMRClosedLoop, or None
    """
    variant_configs(variants)                   # all names and types before building any
    return {name: _variant_loop(name, value) for name, value in (variants or {}).items()}


def looped_form(loop) -> bool:
    """Whether the controller of ``loop`` has a looped form
    (:func:`looped_controller_function`; not exported, see ``_controller_functions``): it
    learns with a Bellman-error extrapolation over a fixed point set (at least 2 points, no
    state-following set) in its step (not in a multi-rate critic step) and has no weight
    bound."""
    c = loop.config.controller
    ext = c.extrapolation
    return (ext is not None and c.learning and loop.policy is None and ext.offsets is None
            and getattr(loop, "critic_step", None) is None
            and len(loop.adp.extrapolation_points) >= 2 and loop.adp.settings.weight_bound is None)


def looped_controller_function(loop, *, name: str, transform=None) -> ca.Function:
    """The controller of ``loop`` with its extrapolation term in loops, for C (MX).

    The SX controller unrolls the Bellman error at every extrapolation point and the Cholesky
    solve of its Gauss–Newton gain (24 points: tens of kB of microcontroller code).  This form
    is the same controller as one MX graph of three parts: the controller of the same
    configuration without extrapolation (its ``W_dot`` is law (18) alone) and ``omega``, one SX
    function; the extrapolation term of
    :func:`wmr_symbolic.engines.extrapolation.looped_extrapolation_rate`, inlined (one body per
    point in CasADi's ``MapSum`` loop, a looped LDLᵀ solve); and their sum
    ``W_dot = (18) + Ẇ_ext`` (or ``Ẇ_ext`` alone without ``trajectory_term``), as in
    :class:`~wmr_symbolic.engines.adp.OnlineADP`.  It equals ``loop.controller`` to rounding
    (the solve is another factorisation), checked by the tests; the closed loops of the
    simulator keep the SX form.

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        ``jit=False``, :func:`looped_form` true.
    name : str
        Function name (the C name).
    transform : callable, optional
        Applied to the two SX parts (e.g. :func:`rewritten`).

    Returns
    -------
    casadi.Function
        The signature of ``loop.controller`` (MX).
    """
    from dataclasses import replace

    from wmr_symbolic.engines.extrapolation import looped_extrapolation_rate
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    if not looped_form(loop):
        raise codegen.CodegenError(f"{name}: expected a controller that learns with a fixed "
                                   f"extrapolation set and no weight bound, found another one")
    cfg, adp = loop.config, loop.adp
    ext = cfg.controller.extrapolation
    base = WMRClosedLoop(replace(cfg, controller=replace(cfg.controller, extrapolation=None)),
                         jit=False).controller
    names_in, names_out = list(base.name_in()), list(base.name_out())
    if names_in != list(loop.controller.name_in()) or names_out != list(
            loop.controller.name_out()):
        raise codegen.CodegenError(f"{name}: expected the controller without extrapolation to "
                                   f"have the signature of the controller, found {names_in} -> "
                                   f"{names_out}")
    sx = base.sx_in()
    arg = dict(zip(names_in, sx))
    omega = loop.interface(arg["meas"], arg["ref"], arg["eta"])[1]
    front = ca.Function(name + "_law18", sx, base.call(sx) + [omega], names_in,
                        names_out + ["omega"], dict(FUNCTION_OPTIONS))
    rate = looped_extrapolation_rate(ext, system=adp.system,
                                     bellman_error_f=adp.bellman_error_f,
                                     name=name + "_extrapolation", transform=transform)
    if transform is not None:
        front = transform(front)
    mx = [ca.MX.sym(n, base.sparsity_in(i)) for i, n in enumerate(names_in)]
    res = front(*mx)
    out = dict(zip(names_out, res[:-1]))
    # inlined: one MX graph calling the SX law (18) and the sums' loop (a nested MX function
    # costs its own copies of inputs and outputs in the C and in the work vector)
    w_ext = rate.call([out["x"], mx[names_in.index("W")], res[-1]], True, False)[0]
    out["W_dot"] = out["W_dot"] + w_ext if ext.trajectory_term else w_ext
    return ca.Function(name, mx, [out[n] for n in names_out], names_in, names_out)


def _controller_functions(loop, prefix: str, rewrite: bool, cache) -> dict:
    # The looped form (looped_controller_function) is not the default: its C has a tenth of the
    # code of the unrolled SX form and a work array of a few hundred entries (CasADi's MapSum),
    # but still more than the 4 kB of code of a Cortex-M4F controller step
    # (tests/test_c_target.py): the law (18) part, CasADi's LDL' solve and the MX glue around
    # the loop come close to that budget before the per-point body is counted.
    step = _rename(prefix + "controller_step", loop.controller)
    update = controller_update_function(loop, name=prefix + "controller_update")
    out = {prefix + "controller_step": step, prefix + "controller_update": update}
    if rewrite:
        out = {k: rewritten(f, cache=cache) for k, f in out.items()}
    if loop.critic_step is not None:   # multi-rate: the critic's update, called every k samples
        out[prefix + "critic_step"] = _rename(prefix + "critic_step", loop.critic_step)
    return out


def critic_step_names(loops) -> tuple:
    """The ``<prefix>critic_step`` functions exported beside :func:`function_names`: one per
    configuration with a multi-rate critic (``controller.critic_interval > 1``; its controller
    step and update then hold W, ``W_dot = 0`` and ``W_next = W``).

    Parameters
    ----------
    loops : dict of str to WMRClosedLoop
        ``{prefix: loop}`` of the exported configurations (primary ``wmr_`` first).
    """
    return tuple(p + "critic_step" for p, lp in loops.items() if lp.critic_step is not None)


def rewritten(f: ca.Function, *, cache=None) -> ca.Function:
    """:func:`wmr_symbolic.engines.sxrewrite.fewer_operations` of ``f``, kept in a cache.

    The rewrite is a deterministic function of ``f``'s graph that takes seconds in Python, so
    with a ``cache`` its result is stored in that build cache (of a result cache: its
    :attr:`~wmr_symbolic.core.cache.ResultCache.build`) as the serialised Function, keyed by the
    SHA-256 of ``f``'s serialisation, the source of :mod:`wmr_symbolic.engines.sxrewrite` and
    the CasADi version.  A stored result generates the
    same C as a computed one (the staleness test of ``generated/`` runs on either).

    Parameters
    ----------
    f : casadi.Function
        An SX function.
    cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional

    Returns
    -------
    casadi.Function
    """
    import hashlib

    from wmr_symbolic.core.cache import as_build_cache, source_hash
    build = as_build_cache(cache, "cache")
    if build.folder is None:
        return sxrewrite.fewer_operations(f)
    inputs = {"function_sha256": hashlib.sha256(f.serialize().encode()).hexdigest(),
              "source": source_hash(sxrewrite), "casadi": ca.__version__}
    stored = build.get("rewritten", inputs)
    if stored is None:
        stored = sxrewrite.fewer_operations(f).serialize()
        build.put("rewritten", inputs, stored)
    return ca.Function.deserialize(stored)


def build_functions(*, config=None, loop=None, variants=None, rewrite: bool = True,
                    cache=None) -> dict:
    """The CasADi functions exported to C, keyed by C name, in file order.

    Parameters
    ----------
    config : wmr_symbolic.robot.scenarios.ScenarioConfig, optional
        Scenario whose nominal parameters and controller settings are baked in (default
        ``line_nominal``).  Ignored if ``loop`` is given.
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop, optional
        An existing closed loop built with ``jit=False`` (saves building one).
    variants : dict of str to ScenarioConfig or WMRClosedLoop, optional
        Further controller configurations, e.g. ``{"learned": cfg}``; names from
        :data:`VARIANT_PREFIXES`.  Each adds ``<prefix>controller_step`` and
        ``<prefix>controller_update``.
    rewrite : bool
        Rewrite the :data:`REWRITTEN` functions with
        :func:`wmr_symbolic.engines.sxrewrite.fewer_operations` (default; ``False`` exports the
        simulator's graph as it is, for comparison).
    cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Keep and reuse the rewritten graphs there (:func:`rewritten`).

    Returns
    -------
    dict of str to casadi.Function
        ``{name: Function}`` for :func:`function_names` (SX functions, no JIT).
    """
    if loop is None:
        loop = export_loop(config)
    elif getattr(loop, "jit", False):
        raise WMRInputError("loop: expected a WMRClosedLoop built with jit=False, found jit=True")
    if not isinstance(rewrite, bool):
        raise WMRTypeError(f"rewrite: expected True or False, found {rewrite!r}")
    loops = variant_loops(variants)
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
        "wmr_policy": _rename("wmr_policy", adp.policy),
        "wmr_critic_value": _rename("wmr_critic_value", adp.critic_value),
        "wmr_observer": observer,
        "wmr_plant_rhs": _rename("wmr_plant_rhs", m.plant_rhs),
        "wmr_closed_loop_step": closed_loop_step_function(loop),
        **_controller_functions(loop, PREFIX, rewrite, cache),
    }
    for name, vloop in loops.items():
        out.update(_controller_functions(vloop, VARIANT_PREFIXES[name], rewrite, cache))
    critic = critic_step_names({PREFIX: loop, **{VARIANT_PREFIXES[n]: lp
                                                 for n, lp in loops.items()}})
    return {k: out[k] for k in function_names(loops) + critic}
