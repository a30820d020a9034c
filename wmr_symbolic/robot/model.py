"""The WMR model as named CasADi functions, converted from the sympy derivation.

:func:`build_model` returns a :class:`WMRModel`: a plain container of CasADi ``SX`` symbols,
expressions and named :class:`casadi.Function` objects, validated once.  Every function takes the
parameter vector ``p`` (shape (10,), :meth:`WMRParams.vector`) as its **last** input, so one model
serves any parameter set (nominal controller model and perturbed plant alike).

Vocabulary and argument order: ``docs/design.md``.

Functions (inputs -> outputs)
-----------------------------
``plant_rhs(xp, tau, tau_d, slip_rate, slip_acc, p) -> xp_dot``
    Plant (1)–(2) with slip, including the μ̇ Coriolis coupling B_μ μ̇ that (2) omits.
``pose_rate(xp, slip_rate, p) -> pose_dot``  (ẋ_M, ẏ_M, θ̇) of (1).
``yaw_rate(xp, slip_rate, p) -> omega``
``error(xp, ref, p) -> e_p``  (3) for the tracked point P = M + L e.
``error_state(xp, ref, slip_rate, p) -> x``  x = (e_p, ė_p + λ e_p).
``error_state_from_pose(pose, pose_rate, ref, p) -> x``  the same from a pose measurement.
``kappa(x, p) -> kappa``, ``det_kappa(x, p) -> det_kappa``
``xi1(x, xp, ref, slip_rate, p) -> xi1``
``M(p)``, ``Q(p)``, ``G(p)``, ``B(omega, p)``, ``C(omega, p)``, ``B_mu(omega, p)``
``E1(x, omega, p)``, ``E(x, omega, p)``, ``Z(x, p)``
``f(x, omega, p) -> f``, ``g_u(x, p) -> g_u``, ``g_d(x, p) -> g_d``  of (7)
``d(xp, ref, slip_rate, slip_acc, tau_d, p) -> d``  the lumped disturbance of (6)
``d_nominal(xp, ref, p) -> d``  d with zero slip and zero τ_d (the part known from the model)
``error_rate(xp, tau, ref, slip_rate, slip_acc, tau_d, p) -> x_dot``  f + g_u τ + g_d d
``kinetic_energy(xp, slip_rate, p) -> T``
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import sympy as sp

from wmr_symbolic.robot import derivation as D

# ---------------------------------------------------------------------------------------------
# sympy -> CasADi
# ---------------------------------------------------------------------------------------------
_FUNCS = {sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
          sp.Abs: ca.fabs}


def to_casadi(expr, mapping):
    """Convert a sympy expression or matrix to CasADi SX.

    Parameters
    ----------
    expr : sympy.Expr or sympy.MatrixBase
    mapping : dict
        sympy Symbol -> casadi SX scalar, for every free symbol of ``expr``.

    Returns
    -------
    casadi.SX
        Same shape as ``expr`` (scalars as 1×1).
    """
    memo = {}

    def conv(e):
        if e in memo:
            return memo[e]
        if e.is_Symbol:
            if e not in mapping:
                raise KeyError(f"symbol {e} has no CasADi counterpart")
            out = mapping[e]
        elif e.is_Integer or e.is_Rational or e.is_Float:
            out = ca.SX(float(e))
        elif e.is_Add:
            out = conv(e.args[0])
            for arg in e.args[1:]:
                out = out + conv(arg)
        elif e.is_Mul:
            out = conv(e.args[0])
            for arg in e.args[1:]:
                out = out * conv(arg)
        elif e.is_Pow:
            base, ex = e.args
            cb = conv(base)
            if ex.is_Integer:
                n = int(ex)
                out = cb ** n if n > 0 else 1 / cb ** (-n)
            elif ex == sp.Rational(1, 2):
                out = ca.sqrt(cb)
            else:
                out = cb ** conv(ex)
        elif e.func in _FUNCS:
            out = _FUNCS[e.func](conv(e.args[0]))
        else:
            raise TypeError(f"cannot convert {e.func.__name__} to CasADi")
        memo[e] = out
        return out

    if isinstance(expr, sp.MatrixBase):
        rows, cols = expr.shape
        out = ca.SX(rows, cols)
        for i in range(rows):
            for j in range(cols):
                out[i, j] = conv(sp.sympify(expr[i, j]))
        return out
    return conv(sp.sympify(expr))


# ---------------------------------------------------------------------------------------------
# the model container
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WMRModel:
    """CasADi symbols, expressions and named functions of the WMR model.

    Attributes
    ----------
    sym : dict of str -> casadi.SX
        The symbols of the vocabulary (``xp``, ``tau``, ``tau_d``, ``slip_rate``, ``slip_acc``,
        ``ref``, ``x``, ``omega``, ``p``).
    expr : dict of str -> casadi.SX
        Derived expressions in those symbols.
    functions : dict of str -> casadi.Function
        Named functions, see the module docstring.
    derivation : wmr_symbolic.robot.derivation.Derivation
        The sympy source of everything.  A model loaded from a cache (:func:`build_model`
        with ``cache``) derives it on first access (:func:`wmr_symbolic.robot.derivation.derive`,
        the slow part of building a model); ``has_derivation`` says whether that is still to come.
    """

    sym: dict
    expr: dict
    functions: dict
    _derivation: D.Derivation | None = field(repr=False)

    @property
    def derivation(self) -> D.Derivation:
        if self._derivation is None:
            object.__setattr__(self, "_derivation", D.derive())
        return self._derivation

    @property
    def has_derivation(self) -> bool:
        """True when :attr:`derivation` is already at hand (built, not loaded)."""
        return self._derivation is not None

    def __getattr__(self, name):
        fns = self.__dict__.get("functions", {})
        if name in fns:
            return fns[name]
        raise AttributeError(name)


def _fn(name, ins, outs):
    return ca.Function(name, [s for _, s in ins], [e for _, e in outs],
                       [n for n, _ in ins], [n for n, _ in outs])


_MODEL: list = []  # the model of this process, built (or loaded) once by build_model


def build_model(*, cache=None) -> WMRModel:
    """Derive (sympy) and convert (CasADi) the whole model, once per process.

    Parameters
    ----------
    cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Load the CasADi functions and expressions from the build cache (of a result cache: its
        :attr:`~wmr_symbolic.core.cache.ResultCache.build`) instead of deriving them (the sympy
        derivation is the slow part of building a model), and store them there after deriving.  The entry is keyed
        by the source of :mod:`wmr_symbolic.robot.derivation` and of this module and by the
        sympy and CasADi versions and checked before it is loaded (a corrupt entry is derived
        again and replaced); the loaded functions are the serialised ones, so everything built
        on them is the same graph.  Only the first call of a process can load: later calls
        return the model already built.  Without a cache the model is derived.

    Returns
    -------
    WMRModel
    """
    from wmr_symbolic.core.cache import as_build_cache
    build = as_build_cache(cache, "cache")
    if _MODEL:
        return _MODEL[0]
    model = _derive_model() if build.folder is None else _cached_model(build)
    _MODEL.append(model)
    return model


def _cached_model(cache) -> WMRModel:
    """The model of the build cache's entry, derived and stored first if there is none.
    Processes that start together (test workers, Dask workers) take turns: one derives, the
    others load."""
    inputs = _cache_inputs()
    value = cache.get("model", inputs)
    if value is not None:
        return _model_from_json(value)
    with cache.lock("model", "derive", what="the model"):
        value = cache.get("model", inputs, warn=False)  # derived by another process meanwhile
        if value is not None:
            return _model_from_json(value)
        model = _derive_model()
        cache.put("model", inputs, _model_to_json(model))
    return model


def _cache_inputs() -> dict:
    import sys

    from wmr_symbolic.core.cache import source_hash
    return {"source": source_hash(D, sys.modules[__name__]), "sympy": sp.__version__,
            "casadi": ca.__version__}


def _model_to_json(m: WMRModel) -> dict:
    syms, exprs = list(m.sym), list(m.expr)
    bundle = ca.Function("model_expressions", [m.sym[k] for k in syms], [m.expr[k] for k in exprs],
                         [f"sym_{k}" for k in syms], [f"expr_{k}" for k in exprs])
    return {"functions": [[k, f.serialize()] for k, f in m.functions.items()],  # in order
            "expressions": bundle.serialize()}


def _model_from_json(value: dict) -> WMRModel:
    bundle = ca.Function.deserialize(value["expressions"])
    names_in = [bundle.name_in(i) for i in range(bundle.n_in())]
    sym = {n[4:]: ca.SX.sym(n[4:], *bundle.sparsity_in(i).shape) for i, n in enumerate(names_in)}
    out = bundle.call({n: sym[n[4:]] for n in names_in})
    expr = {bundle.name_out(i)[5:]: out[bundle.name_out(i)] for i in range(bundle.n_out())}
    functions = {k: ca.Function.deserialize(v) for k, v in value["functions"]}
    return WMRModel(sym=sym, expr=expr, functions=functions, _derivation=None)


def _derive_model() -> WMRModel:
    der = D.derive()
    xp = ca.SX.sym("xp", 5)
    tau = ca.SX.sym("tau", 2)
    tau_d = ca.SX.sym("tau_d", 2)
    slip_rate = ca.SX.sym("slip_rate", 3)
    slip_acc = ca.SX.sym("slip_acc", 3)
    ref = ca.SX.sym("ref", 6)
    x = ca.SX.sym("x", 4)
    omega = ca.SX.sym("omega")
    p = ca.SX.sym("p", 10)
    sym = dict(xp=xp, tau=tau, tau_d=tau_d, slip_rate=slip_rate, slip_acc=slip_acc, ref=ref, x=x,
               omega=omega, p=p)

    base = {s: p[i] for i, s in enumerate(D.PARAMS)}
    base.update({D.x_M: xp[0], D.y_M: xp[1], D.theta: xp[2], D.dphi_R: xp[3], D.dphi_L: xp[4]})
    base.update({s: slip_rate[i] for i, s in enumerate(D.slip_rate)})
    base.update({s: slip_acc[i] for i, s in enumerate(D.slip_acc)})
    base.update({s: ref[i] for i, s in enumerate(D.ref)})
    base.update({D.tau_R: tau[0], D.tau_L: tau[1], D.tau_dR: tau_d[0], D.tau_dL: tau_d[1]})

    def cx(expr, extra=None):
        mp = dict(base)
        if extra:
            mp.update(extra)
        return to_casadi(expr, mp)

    # --- dynamics -----------------------------------------------------------------------
    om_true = cx(der.omega_kin)
    e_p = cx(der.e_p_expr)
    Mm = cx(der.M)
    rest = cx(der.eom_residual.subs({D.ddphi_R: 0, D.ddphi_L: 0}), {D.omega: om_true})
    v_dot = -ca.solve(Mm, rest)
    pose_dot = cx(der.pose_rate)
    xp_dot = ca.vertcat(pose_dot, v_dot)
    # --- error model ----------------------------------------------------------------------
    ex = {D.e_p1: x[0], D.e_p2: x[1], D.x2_1: x[2], D.x2_2: x[3], D.omega: omega}
    ep_map = {D.e_p1: e_p[0], D.e_p2: e_p[1], D.omega: om_true}
    kappa_xp = cx(der.kappa, ep_map)
    xi1_xp = cx(der.xi1, ep_map)
    lam_ = p[8]
    e_dot = ca.mtimes(kappa_xp, xp[3:5]) + xi1_xp
    x_true = ca.vertcat(e_p, e_dot + lam_ * e_p)
    d_true = cx(der.d, ep_map)
    d_nom = ca.substitute([d_true], [slip_rate, slip_acc, tau_d],
                          [ca.SX.zeros(3), ca.SX.zeros(3), ca.SX.zeros(2)])[0]
    f_x = cx(der.f, ex)
    g_u_x = cx(der.g_u, ex)
    g_d_x = cx(der.g_d, ex)
    f_true = ca.substitute(f_x, ca.vertcat(x, omega), ca.vertcat(x_true, om_true))
    g_u_true = ca.substitute(g_u_x, x, x_true)
    x_dot = f_true + ca.mtimes(g_u_true, tau) + ca.mtimes(cx(der.g_d), d_true)
    # the error state from a measurement of pose and pose rate (what a controller sees):
    # ė_p by automatic differentiation of e_p(pose, T) along (pose_rate, Ṫ)
    pose = ca.SX.sym("pose", 3)
    prate = ca.SX.sym("pose_rate", 3)
    e_pose = ca.substitute(e_p, xp[0:3], pose)
    e_pose_dot = (ca.mtimes(ca.jacobian(e_pose, pose), prate)
                  + ca.mtimes(ca.jacobian(e_pose, ref[0:2]), ref[2:4]))
    x_meas = ca.vertcat(e_pose, e_pose_dot + p[8] * e_pose)
    T_kin = cx(der.T_kin, {D.omega: om_true})

    expr = dict(xp_dot=xp_dot, pose_dot=pose_dot, omega=om_true, e_p=e_p, x=x_true, d=d_true,
                d_nominal=d_nom, f=f_x, g_u=g_u_x, g_d=g_d_x, x_dot=x_dot, T=T_kin)

    F = {}
    F["plant_rhs"] = _fn("plant_rhs", [("xp", xp), ("tau", tau), ("tau_d", tau_d),
                                       ("slip_rate", slip_rate), ("slip_acc", slip_acc), ("p", p)],
                         [("xp_dot", xp_dot)])
    F["pose_rate"] = _fn("pose_rate", [("xp", xp), ("slip_rate", slip_rate), ("p", p)],
                         [("pose_dot", pose_dot)])
    F["yaw_rate"] = _fn("yaw_rate", [("xp", xp), ("slip_rate", slip_rate), ("p", p)],
                        [("omega", om_true)])
    F["error"] = _fn("error", [("xp", xp), ("ref", ref), ("p", p)], [("e_p", e_p)])
    F["error_state"] = _fn("error_state", [("xp", xp), ("ref", ref), ("slip_rate", slip_rate),
                                           ("p", p)], [("x", x_true)])
    F["error_state_from_pose"] = _fn("error_state_from_pose", [("pose", pose), ("pose_rate", prate),
                                                               ("ref", ref), ("p", p)], [("x", x_meas)])
    F["kappa"] = _fn("kappa", [("x", x), ("p", p)], [("kappa", cx(der.kappa, ex))])
    F["det_kappa"] = _fn("det_kappa", [("x", x), ("p", p)], [("det_kappa", cx(der.det_kappa, ex))])
    F["xi1"] = _fn("xi1", [("x", x), ("xp", xp), ("ref", ref), ("slip_rate", slip_rate), ("p", p)],
                   [("xi1", cx(der.xi1, ex))])
    for name in ("M", "Q", "G"):
        F[name] = _fn(name, [("p", p)], [(name, cx(getattr(der, name)))])
    for name in ("B", "C", "B_mu"):
        F[name] = _fn(name, [("omega", omega), ("p", p)], [(name, cx(getattr(der, name), ex))])
    F["E1"] = _fn("E1", [("x", x), ("omega", omega), ("p", p)], [("E1", cx(der.E1, ex))])
    F["E"] = _fn("E", [("x", x), ("omega", omega), ("p", p)], [("E", cx(der.E, ex))])
    F["Z"] = _fn("Z", [("x", x), ("p", p)], [("Z", cx(der.Z, ex))])
    F["f"] = _fn("f", [("x", x), ("omega", omega), ("p", p)], [("f", f_x)])
    F["g_u"] = _fn("g_u", [("x", x), ("p", p)], [("g_u", g_u_x)])
    F["g_d"] = _fn("g_d", [("x", x), ("p", p)], [("g_d", g_d_x)])
    F["d"] = _fn("d", [("xp", xp), ("ref", ref), ("slip_rate", slip_rate), ("slip_acc", slip_acc),
                       ("tau_d", tau_d), ("p", p)], [("d", d_true)])
    F["d_nominal"] = _fn("d_nominal", [("xp", xp), ("ref", ref), ("p", p)], [("d", d_nom)])
    F["error_rate"] = _fn("error_rate", [("xp", xp), ("tau", tau), ("ref", ref),
                                         ("slip_rate", slip_rate), ("slip_acc", slip_acc),
                                         ("tau_d", tau_d), ("p", p)], [("x_dot", x_dot)])
    F["kinetic_energy"] = _fn("kinetic_energy", [("xp", xp), ("slip_rate", slip_rate), ("p", p)],
                              [("T", T_kin)])
    return WMRModel(sym=sym, expr=expr, functions=F, _derivation=der)


def numeric(fn: ca.Function, **kwargs) -> np.ndarray:
    """Evaluate a model function by input name and return its (first) output as numpy.

    Example: ``numeric(model.kappa, x=[0, 0, 0, 0], p=WMRParams().vector())``.
    Missing or unknown input names raise :class:`~wmr_symbolic.core.errors.WMRInputError`.
    """
    from wmr_symbolic.core.checks import as_array
    from wmr_symbolic.core.errors import WMRInputError
    names = fn.name_in()
    unknown = sorted(set(kwargs) - set(names))
    missing = [n for n in names if n not in kwargs]
    if unknown or missing:
        raise WMRInputError(f"{fn.name()}: expected inputs {names}, found unknown {unknown}, "
                            f"missing {missing}")
    args = []
    for i, n in enumerate(names):
        val = np.atleast_1d(kwargs[n]) if np.ndim(kwargs[n]) == 0 else kwargs[n]
        shape = ((fn.size1_in(i),) if fn.size2_in(i) == 1 else (fn.size1_in(i), fn.size2_in(i)))
        args.append(as_array(val, f"{fn.name()}.{n}", shape))
    out = np.array(fn(*args)) if fn.n_out() == 1 else np.array(fn(*args)[0])
    return out.squeeze() if out.shape[1] == 1 else out
