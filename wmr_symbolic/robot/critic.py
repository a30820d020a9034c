"""The WMR's critic as a design choice: its basis, its default initial weights, its offline design.

The critic of every WMR closed loop is V̂(x) = WᵀΦ(x) over the error state x (4 states).  Its
basis Φ is a setting of the scenario, :class:`CriticSpec` (TOML ``[controller.critic]``):

* ``degrees = [2, 3, 4]``: every monomial of x of these total degrees
  (:func:`wmr_symbolic.engines.basis.polynomial_basis`, its order of the weights);
* or ``monomials = [[e1, e2, e3, e4], ...]``: exponent rows, one per weight, in the order given
  (``[2, 0, 0, 0]`` is x1², ``[1, 0, 1, 0]`` is x1·x3);
* ``design = true``: the default initial weights are the critic designed offline for the
  scenario (:func:`designed_weights`) instead of the LQR weights.

The default is today's quadratic basis, ``degrees = [2]``, with the weight order of
:func:`~wmr_symbolic.engines.basis.quadratic_basis` (so the ``paper`` and ``learned`` presets and
every number computed with them stay what they are).

Default initial weights (:func:`default_weights`)
    the quadratic basis: :data:`DEFAULT_W0` (V0 = |x|², a deliberately uninformed start that
    lets the paper's law show what it learns); any other basis: the LQR weights of the
    scenario's problem on the quadratic monomials and zero elsewhere (:func:`lqr_weights`:
    V0 = xᵀPx, the best quadratic value function near x = 0), or with ``design = true`` the
    offline design.

Offline design (:func:`designed_weights`)
    least-squares policy iteration at fixed points
    (:class:`~wmr_symbolic.engines.critic_design.CriticDesigner`) on system (9) of the scenario
    — its nominal model, Q and R, ω at the reference's yaw rate — from the LQR weights, with
    :data:`DESIGN_SETTINGS`; kept in memory per problem and basis, so that building a loop
    twice designs once.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np

from wmr_symbolic.core.checks import check_keys
from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError
from wmr_symbolic.engines.critic_design import CriticDesignSettings

__all__ = ["N_STATES", "DEFAULT_W0", "DESIGN_SETTINGS", "CriticSpec", "critic_from_mapping",
           "basis_of", "nominal_system", "default_weights", "lqr_weights", "lqr_solution", "reference_yaw_rate",
           "designed_critic", "designed_weights"]

#: Number of error states x = (e_p, x2) the critic is a function of.
N_STATES = 4

#: Default initial critic weights of the quadratic basis: V0 = xᵀP0x with P0 = diag(1, 1, 1, 1),
#: i.e. W0 = 1 on the squares, 0 on the cross terms.  A deliberately uninformed start (not the
#: LQR solution) so that learning is visible.
DEFAULT_W0 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0)

#: Where and how the critic of a ``design = true`` spec is designed offline: 12 points per
#: weight in the box the comparison samples its HJB residual from (x1 in [-0.2, 0.5] m, x2..x4 in
#: [-0.5, 0.5]: centre (0.15, 0, 0, 0), half sides (0.35, 0.5, 0.5, 0.5)) and 6 more per weight
#: in the inner box |x - (0.15, 0, 0, 0)|inf <= 0.3 the runs start from and cross, each row of
#: the regression scaled by 1/r (the relative HJB residual), seeds 0 and 2.  Measured over four
#: seed pairs, frozen policy against J*_0 on the 10 poses of the comparison: own pose
#: 1.0022-1.0036 (line) and 1.0016-1.0028 (circle), worst pose 1.0053-1.0064 and 1.0062-1.0076,
#: median relative HJB residual on 2000 states of the comparison's box (another seed than its
#: own) 0.0092-0.0099.  The inner box alone (6 per weight, unscaled rows) gave a better own
#: pose (1.0017-1.0024) but a worst pose of 1.0084-1.0098 and a residual of 0.013-0.014;
#: the comparison's box alone with unscaled rows 1.0074-1.0154 on the worst pose.  Degrees:
#: 2 (10 weights) 1.034 on line's own pose, 2-3 (30) 1.021, 2-4 (65) about 1.002: the odd
#: degree matters (the tracking problem is not symmetric in x).
DESIGN_SETTINGS = CriticDesignSettings(
    region="box", radius=np.array([0.35, 0.5, 0.5, 0.5]), centre=np.array([0.15, 0.0, 0.0, 0.0]),
    points_per_weight=12.0, seed=0, row_weights="relative",
    also_regions=(CriticDesignSettings(region="box", radius=0.3,
                                       centre=np.array([0.15, 0.0, 0.0, 0.0]),
                                       points_per_weight=6.0, seed=2),))

_QUADRATIC = tuple(itertools.combinations_with_replacement(range(N_STATES), 2))


def _exponents(index: tuple) -> tuple:
    return tuple(index.count(i) for i in range(N_STATES))


@dataclass(frozen=True, kw_only=True)
class CriticSpec:
    """The critic's basis Φ(x) of the error state x (TOML ``[controller.critic]``).

    Parameters
    ----------
    degrees : sequence of int, or None
        Total degrees of the monomials of x (each >= 2, distinct), in the order given; within a
        degree the order of :func:`~wmr_symbolic.engines.basis.polynomial_basis`.  Default
        ``(2,)``: the quadratic basis of 10 weights.
    monomials : sequence of 4 non-negative ints per row, or None
        Instead of ``degrees``: one exponent row ``(e1, e2, e3, e4)`` per weight (the monomial
        x1^e1 x2^e2 x3^e3 x4^e4, total degree >= 2, no row twice), in this order.  Exactly one of
        ``degrees`` and ``monomials`` is given.
    design : bool
        The default initial weights are the critic designed offline for the scenario
        (:func:`designed_weights`, settings :data:`DESIGN_SETTINGS`); default false (see
        :func:`default_weights`).

    Raises
    ------
    ConfigError, ParameterError, WMRTypeError
        Naming the key (``controller.critic.<key>``), what was expected and what was found.
    """

    degrees: tuple | None = (2,)
    monomials: tuple | None = None
    design: bool = False

    def __post_init__(self):
        where = "controller.critic"
        if (self.degrees is None) == (self.monomials is None):
            raise ConfigError(f"{where}: expected exactly one of degrees and monomials, found "
                              f"{'both' if self.degrees is not None else 'neither'}")
        if not isinstance(self.design, bool):
            raise WMRTypeError(f"{where}.design: expected true or false, found {self.design!r}")
        if self.degrees is not None:
            degs = _int_row(self.degrees, f"{where}.degrees")
            if not degs or any(d < 2 for d in degs) or len(set(degs)) != len(degs):
                raise ParameterError(f"{where}.degrees: expected distinct integers >= 2, found "
                                     f"{list(degs)}")
            object.__setattr__(self, "degrees", degs)
        else:
            if isinstance(self.monomials, (str, bytes)) or not hasattr(self.monomials, "__iter__"):
                raise WMRTypeError(f"{where}.monomials: expected rows of {N_STATES} exponents, "
                                   f"found {self.monomials!r}")
            rows = tuple(_int_row(r, f"{where}.monomials[{i}]") for i, r in
                         enumerate(self.monomials))
            if not rows:
                raise ParameterError(f"{where}.monomials: expected at least one row, found []")
            for i, r in enumerate(rows):
                if len(r) != N_STATES or min(r) < 0 or sum(r) < 2:
                    raise ParameterError(f"{where}.monomials[{i}]: expected {N_STATES} exponents "
                                         f">= 0 of total degree >= 2, found {list(r)}")
            if len(set(rows)) != len(rows):
                dup = next(r for r in rows if rows.count(r) > 1)
                raise ParameterError(f"{where}.monomials: expected distinct rows, found "
                                     f"{list(dup)} twice")
            object.__setattr__(self, "monomials", rows)

    @property
    def indices(self) -> tuple:
        """The monomials as index tuples of :mod:`wmr_symbolic.engines.basis` (``(0, 0, 1)`` is
        x1²·x2), in the order of the weights."""
        if self.degrees is not None:
            return tuple(m for d in self.degrees
                         for m in itertools.combinations_with_replacement(range(N_STATES), d))
        return tuple(tuple(i for i in range(N_STATES) for _ in range(e[i]))
                     for e in self.monomials)

    @property
    def n_weights(self) -> int:
        """Number of critic weights N."""
        return len(self.indices)

    @property
    def quadratic(self) -> bool:
        """The basis is the quadratic basis of 10 weights in its own order."""
        return self.indices == _QUADRATIC

    @property
    def labels(self) -> tuple:
        """One label per weight (``x1^2*x2``, components counted from 1)."""
        from wmr_symbolic.engines.basis import monomial_label
        return tuple(monomial_label(m) for m in self.indices)

    def to_dict(self) -> dict:
        """The TOML form (``degrees`` or ``monomials``, and ``design``)."""
        out = {"design": self.design}
        if self.degrees is not None:
            out["degrees"] = list(self.degrees)
        else:
            out["monomials"] = [list(r) for r in self.monomials]
        return out


def _int_row(value, name) -> tuple:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise WMRTypeError(f"{name}: expected a list of integers, found {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise WMRTypeError(f"{name}: expected a list of integers, found {list(value)!r}")
        out.append(int(v))
    return tuple(out)


def critic_from_mapping(table, *, where: str, base: CriticSpec | None = None) -> CriticSpec:
    """``CriticSpec`` from a TOML table, key by key over ``base`` (as every other table).

    ``degrees`` in the table replaces the base's ``monomials`` and the other way round (the two
    are alternatives); ``design`` keeps the base's unless given.
    """
    if not isinstance(table, dict):
        raise WMRTypeError(f"{where}: expected a table, found {type(table).__name__}")
    check_keys(table, {f.name for f in fields(CriticSpec)}, where)
    table = dict(table)
    if "monomials" in table and "degrees" not in table:
        table["degrees"] = None
    if "degrees" in table and "monomials" not in table:
        table["monomials"] = None
    try:
        return replace(base or CriticSpec(), **table)
    except (ConfigError, ParameterError, WMRTypeError) as exc:
        raise type(exc)(f"{where}: {exc}") from None


def basis_of(spec: CriticSpec):
    """The :class:`~wmr_symbolic.engines.basis.CriticBasis` of ``spec`` (a fresh symbol x (4))."""
    import casadi as ca

    from wmr_symbolic.engines.basis import CriticBasis, polynomial_basis
    if not isinstance(spec, CriticSpec):
        raise WMRTypeError(f"critic: expected CriticSpec, found {type(spec).__name__}")
    if spec.degrees is not None:
        return polynomial_basis(N_STATES, spec.degrees)
    x = ca.SX.sym("x", N_STATES)
    terms = []
    for m in spec.indices:
        e = ca.SX(1)
        for i in m:
            e = e * x[i]
        terms.append(e)
    return CriticBasis(x=x, phi=ca.vertcat(*terms), labels=spec.labels, monomials=spec.indices)


def nominal_system(params_vector):
    """System (9) of the nominal model, ``ẋ = f(x, ω) + g_u(x) u`` (x (4), ω the measured yaw
    rate, named ``omega``), with the parameter vector ``params_vector`` (10,) baked in: a
    :class:`~wmr_symbolic.engines.control_affine.ControlAffineSystem` (the critic's system, also
    of :func:`wmr_symbolic.robot.control.controller_parts`)."""
    import casadi as ca

    from wmr_symbolic.engines.control_affine import ControlAffineSystem
    from wmr_symbolic.robot.model import build_model
    model = build_model()
    p_nom = ca.DM(list(params_vector))
    x = ca.SX.sym("x", N_STATES)
    omega = ca.SX.sym("omega")
    return ControlAffineSystem(x=x, f=model.f(x, omega, p_nom), g=model.g_u(x, p_nom), w=omega,
                               w_name="omega")


def reference_yaw_rate(cfg) -> float:
    """Yaw rate of the reference at t = 0 [rad/s]: 0 on a line (and a switch, which starts on
    one), v/R on a circle."""
    ref = cfg.reference
    return ref.speed / ref.radius if ref.kind == "circle" else 0.0


@lru_cache(maxsize=64)
def _care(params_vector: tuple, Q_diag: tuple, R_diag: tuple, omega: float) -> tuple:
    import casadi as ca

    from wmr_symbolic.engines.lqr import lqr
    from wmr_symbolic.robot.model import build_model
    m = build_model()
    p = ca.DM(list(params_vector))
    x = ca.SX.sym("x", N_STATES)
    A = np.array(ca.Function("A0", [x], [ca.jacobian(m.f(x, omega, p), x)])(np.zeros(N_STATES)))
    B = np.array(m.g_u(np.zeros(N_STATES), p))
    res = lqr(A, B, np.diag(Q_diag), np.diag(R_diag))
    P = np.array(res.P)
    P.setflags(write=False)
    return A, B, P


def lqr_solution(cfg, *, omega: float) -> np.ndarray:
    """CARE solution ``P`` (4, 4) of system (9) of ``cfg`` linearised at x = 0 and the yaw rate
    ``omega`` [rad/s] (nominal parameters, the scenario's Q and R; cached per process,
    read-only).

    ``A = ∂f/∂x (0, ω)`` and ``B = g_u(0)``; ``x0ᵀPx0`` is the LQR-predicted optimal cost of the
    linearised problem from ``x0``.
    """
    return _care(tuple(cfg.params.vector()), cfg.controller.Q_diag, cfg.controller.R_diag,
                 float(omega))[2]


def lqr_weights(cfg, spec: CriticSpec) -> np.ndarray:
    """The LQR weights of ``cfg``'s problem (P at the reference yaw rate) in the basis of
    ``spec``: ``W[(i,j)]`` from P on the quadratic monomials, zero elsewhere, shape (N,).

    Raises
    ------
    ConfigError
        The basis lacks a quadratic monomial (the LQR value function is not in it).
    """
    idx = {m: k for k, m in enumerate(spec.indices)}
    missing = [m for m in _QUADRATIC if m not in idx]
    if missing:
        raise ConfigError(f"controller.critic: expected every quadratic monomial for the default "
                          f"initial weights (LQR's), found {len(missing)} missing, e.g. "
                          f"{list(_exponents(missing[0]))}; give [initial] weights")
    P = lqr_solution(cfg, omega=reference_yaw_rate(cfg))
    W = np.zeros(spec.n_weights)
    for (i, j) in _QUADRATIC:
        W[idx[(i, j)]] = P[i, i] if i == j else P[i, j] + P[j, i]
    return W


def _design_key(cfg, spec: CriticSpec) -> tuple:
    return (tuple(cfg.params.vector()), cfg.controller.Q_diag, cfg.controller.R_diag,
            float(reference_yaw_rate(cfg)), replace(spec, design=False))


@lru_cache(maxsize=32)
def _design(key: tuple):
    from wmr_symbolic.engines.critic_design import CriticDesigner
    params_vector, Q_diag, R_diag, omega, spec = key
    basis = basis_of(spec)
    designer = CriticDesigner(system=nominal_system(params_vector), basis=basis,
                              Q=np.diag(Q_diag), R=np.diag(R_diag))
    P = _care(params_vector, Q_diag, R_diag, omega)[2]
    res = designer.design(settings=DESIGN_SETTINGS, W0=basis.weights_from_matrix(P), w=[omega])
    return res.raise_for_status(), designer


def designed_critic(cfg, spec: CriticSpec | None = None):
    """The critic of ``cfg`` designed offline (see the module docstring), kept per process.

    Parameters
    ----------
    cfg : ScenarioConfig
        Its nominal model, Q, R and reference (the yaw rate ω is held at
        :func:`reference_yaw_rate`).
    spec : CriticSpec, optional
        The basis (default ``cfg.controller.critic``).

    Returns
    -------
    (CriticDesign, CriticDesigner)
        The design (status, weights, iterations, conditioning, HJB residuals) and its designer
        (for :meth:`~wmr_symbolic.engines.critic_design.CriticDesigner.frozen_policy`).  Built
        once per problem and basis in a process (the same objects the next time).

    Raises
    ------
    wmr_symbolic.core.errors.NumericalFailure
        The design did not converge (its status and message say why).
    """
    spec = cfg.controller.critic if spec is None else spec
    return _design(_design_key(cfg, spec))


def designed_weights(cfg, spec: CriticSpec | None = None) -> np.ndarray:
    """The weights (N,) of :func:`designed_critic` (a copy)."""
    return np.array(designed_critic(cfg, spec)[0].W, dtype=float)


def default_weights(cfg) -> tuple:
    """The default initial weights of ``cfg``'s critic (``ScenarioConfig.W0`` when not given).

    :data:`DEFAULT_W0` for the quadratic basis without ``design``; the offline design with
    ``design = true``; else :func:`lqr_weights`.
    """
    spec = cfg.controller.critic
    if spec.design:
        W = designed_weights(cfg, spec)
    elif spec.quadratic:
        return DEFAULT_W0
    else:
        W = lqr_weights(cfg, spec)
    return tuple(float(w) for w in W)
