"""``wmr derive``: write the human-readable derivation and ``model.json``.

The Markdown document shows every derived quantity in symbolic form (LaTeX from sympy's printer)
and with the numbers of the chosen parameters, the conventions, the singularity analysis of κ and
every deviation from the paper.  Output is deterministic: a rerun is byte-identical.
"""

from __future__ import annotations

from dataclasses import replace

import sympy as sp

from wmr_symbolic.core.artifacts import (
    commented_header,
    inputs_hash,
    json_text,
    staged_output,
)
from wmr_symbolic.robot import derivation as D
from wmr_symbolic.robot.params import PARAM_NAMES, WMRParams

COMMAND = "wmr derive"

MODEL_JSON_KEYS = {
    "params": "parameter values used (SI units, see WMRParams)",
    "M": "inertia matrix M of (2) [kg m^2], 2x2",
    "Q": "coefficient of the longitudinal slip acceleration (mu_R'', mu_L'') in (2) [kg m], 2x2",
    "G": "coefficient of the lateral slip acceleration delta'' in (2) [kg m], 2x1",
    "B_per_omega": "B / omega: the Coriolis matrix of (2) divided by the yaw rate [kg m^2], 2x2",
    "C_per_omega": "C / omega: coefficient of delta' in (2) divided by the yaw rate [kg m], 2x1",
    "B_mu_per_omega": "B_mu / omega: coefficient of (mu_R', mu_L') (not in the paper's (2)) "
                      "divided by the yaw rate [kg m], 2x2",
    "kappa_at_origin": "kappa of (4) at e_p = 0, theta = 0, omega = 0 [m/rad], 2x2",
    "Z_at_origin": "Z = kappa M^-1 of (6) at e_p = 0 [1/(kg m)], 2x2",
    "E1_at_origin": "E1 = -kappa M^-1 B of (6) at e_p = 0, omega = 0 [1/s], 2x2",
    "det_kappa": "closed form of det(kappa) (sympy string)",
    "det_kappa_at_origin": "det(kappa) at e_p = 0 [m^2/rad^2]",
    "_keys": "this table",
    "_generated_by": "command that wrote this file",
    "_inputs_sha256": "hash of the inputs (parameters, tool versions)",
}


def _num(params: WMRParams):
    # exact rationals of the decimal values, so that Table 1 numbers come out exactly
    return {s: sp.Rational(repr(getattr(params, n))) for s, n in zip(D.PARAMS, PARAM_NAMES)}


def _mat(expr, subs) -> list:
    m = sp.Matrix(expr).subs(subs)
    return [[float(sp.N(m[i, j], 17)) for j in range(m.shape[1])] for i in range(m.shape[0])]


def _fmt_matrix(rows) -> str:
    body = r" \\ ".join(" & ".join(f"{v:.6g}" for v in row) for row in rows)
    return r"\begin{bmatrix}" + body + r"\end{bmatrix}"


def _tex(expr) -> str:
    return sp.latex(expr, mat_delim="[", mat_str="matrix")


def model_data(params: WMRParams) -> dict:
    """The content of ``model.json`` (without header keys)."""
    der = D.derive()
    nv = _num(params)
    origin = {D.e_p1: 0, D.e_p2: 0, D.theta: 0, D.omega: 0, **nv}
    w1 = {D.omega: 1, **nv}
    return {
        "params": params.as_dict(),
        "M": _mat(der.M, nv),
        "Q": _mat(der.Q, nv),
        "G": _mat(der.G, nv),
        "B_per_omega": _mat(der.B, w1),
        "C_per_omega": _mat(der.C, w1),
        "B_mu_per_omega": _mat(der.B_mu, w1),
        "kappa_at_origin": _mat(der.kappa, origin),
        "Z_at_origin": _mat(der.Z, origin),
        "E1_at_origin": _mat(der.E1, origin),
        "det_kappa": str(der.det_kappa),
        "det_kappa_at_origin": float(sp.N(der.det_kappa.subs(origin), 17)),
    }


DEVIATIONS = [
    ("Tracked point", "The paper tracks the axle midpoint M. Then det κ = −r² e_p1/(2b) vanishes "
     "on the reference itself, while the design needs κ⁻¹ (E = E1 κ⁻¹) and Z⁻¹ (u_d = −Z⁻¹ d̂). "
     "The toolkit tracks P = M + L e with default L = a (the centre of mass G); L = 0 is kept as "
     "the literal mode and its singularity is reported."),
    ("μ̇ coupling", "The Lagrange derivation with prescribed slip produces a Coriolis coupling "
     "B_μ μ̇ = (r m_G a ω/(2b))·[[0, 1], [−1, 0]] μ̇ that the paper's (2) omits. It is kept in the "
     "simulated plant and in ξ2 (so in d); the controller's nominal model (f, g_u) does not "
     "contain it, the observer has to absorb it."),
    ("Typo in (2)", "(2) writes M v̈; the derivation gives M v̇ (v is already a velocity)."),
    ("d is not only a disturbance", "d = ξ3 − E1 κ⁻¹ ξ1 contains known nominal terms (κ̇ v, λκv, "
     "ξ̇1, λξ1 and the reference feed-forward). With zero slip and τ_d = 0 it is not zero. "
     "`d_nominal` gives that part; compensating it from the model is an option beyond the paper."),
    ("f depends on ω", "E = E1 κ⁻¹ contains B ∝ ω, so f(x) of (7) also depends on the measured yaw "
     "rate ω (not a function of the error state x alone). The toolkit's f takes (x, ω)."),
    ("λ", "The paper does not give λ; the default is λ = 1 s⁻¹ (documented in WMRParams)."),
    ("γ", "γ = diag(1000, 1000, 1000, 1, 1, 1, 1, 1) of Section 4 has eight entries and no stated "
     "role; the toolkit does not use it (no interpretation is invented)."),
]


def markdown(params: WMRParams, digest: str) -> str:
    der = D.derive()
    nv = _num(params)
    data = model_data(params)
    o = []
    w = o.append
    w(commented_header(COMMAND, digest, "md"))
    w("# Derivation of the WMR model (1)–(7)\n")
    w("Everything below is computed by `wmr_symbolic.robot.derivation` (sympy) from the kinetic energy "
      "and the slip kinematics; nothing is typed in from the paper. The same expressions are "
      "converted to the CasADi functions of `wmr_symbolic.robot.model`.\n")
    w("## Conventions\n")
    w("- Generalized coordinates q = (x_M, y_M, θ, φ_R, φ_L); v = (φ̇_R, φ̇_L). Heading "
      "e = (cos θ, sin θ), lateral n = (−sin θ, cos θ) to the robot's left.\n"
      "- G = M + a e (centre of mass of the platform); right wheel centre M − b n, left M + b n.\n"
      "- Longitudinal slip μ_R, μ_L [m]: distance a wheel centre moved along e beyond pure "
      "rolling, i.e. its forward speed is r φ̇ + μ̇ (μ̇ > 0 skid, μ̇ < 0 spin). Lateral slip δ "
      "[m]: displacement of M along n.\n"
      "- Slips are prescribed motions; the ground forces enforcing the three velocity "
      "constraints do no work on δq = S δφ, so the equations of motion are the projection "
      "Sᵀ(d/dt ∂T/∂q̇ − ∂T/∂q) = τ − τ_d.\n"
      "- All velocity terms come out as ω·(linear in v, μ̇, δ̇); where ω appears squared one factor "
      "is replaced by the kinematics (1). This gives the paper's B v and C δ̇ with B, C ∝ ω.\n"
      f"- Tracked point P = M + L e, L = {params.L:g} m (default L = a: the centre of mass).\n")
    w("## Parameters\n")
    w("| name | value | unit | meaning |\n|---|---|---|---|\n")
    for row in WMRParams.describe():
        w(f"| `{row['name']}` | {getattr(params, row['name']):g} | {row['unit']} | {row['meaning']} |\n")
    w("\n## Kinematics (1)\n")
    w(f"$$\\beta = {_tex(der.beta)}, \\qquad \\omega = \\dot\\theta = {_tex(der.omega_kin)}$$\n\n")
    w(f"$$\\begin{{bmatrix}}\\dot x_M\\\\ \\dot y_M\\\\ \\dot\\theta\\end{{bmatrix}} = {_tex(der.pose_rate)}$$\n\n")
    w("## Dynamics (2)\n")
    w("$$M\\dot v + B v + B_\\mu \\dot\\mu + Q\\ddot\\mu + C\\dot\\delta + G\\ddot\\delta + \\tau_d = \\tau$$\n\n")
    for name, tex in (("M", "M"), ("Q", "Q"), ("G", "G"), ("B", "B"), ("C", "C"), ("B_mu", "B_\\mu")):
        w(f"$${tex} = {_tex(getattr(der, name))}$$\n\n")
    w("With the parameters above:\n\n")
    for key, tex in (("M", "M"), ("Q", "Q"), ("G", "G"), ("B_per_omega", "B/\\omega"),
                     ("C_per_omega", "C/\\omega"), ("B_mu_per_omega", "B_\\mu/\\omega")):
        w(f"$${tex} = {_fmt_matrix(data[key])}$$\n\n")
    w("Checks (run by the test suite): M equals the closed form "
      "M = [[I_w + r²(m b² + I)/(4b²), r²(m b² − I)/(4b²)], [·, ·]] with m = m_G + 2m_w, "
      "I = I_G + m_G a² + 2m_w b² + 2I_D; B is skew-symmetric, so with no slip and τ_d = 0 "
      "d/dt T − τᵀv reduces to 0; an independent Newton–Euler derivation "
      "(`wmr_symbolic.robot.newton_euler`) gives the same torques (difference reduces to 0).\n\n")
    w("## Error model (3)–(7)\n")
    w(f"$$e_p = H\\,(T - P) = {_tex(der.e_p_expr)}$$\n\n")
    w(f"$$\\dot e_p = \\kappa v + \\xi_1, \\qquad \\kappa = {_tex(der.kappa)}$$\n\n")
    w(f"$$\\xi_1 = {_tex(der.xi1)}$$\n\n")
    w(f"$$\\det\\kappa = {_tex(der.det_kappa)}$$\n\n")
    w("x = (x1, x2) = (e_p, ė_p + λ e_p); ξ2 = −M⁻¹(Qμ̈ + Cδ̇ + Gδ̈ + τ_d + B_μ μ̇), "
      "ξ3 = κξ2 + κ̇v + ξ̇1 + λκv + λξ1, E1 = −κM⁻¹B, E = E1κ⁻¹, Z = κM⁻¹, d = ξ3 − E1κ⁻¹ξ1, "
      f"f = [x2 − λx1; E x2 − Eλx1], g_u = [0; Z], g_d = [0; I]. (d has "
      f"{sp.count_ops(der.d)} operations unexpanded and is not printed.)\n\n")
    for name, tex in (("Z", "Z"), ("E1", "E_1"), ("E", "E")):
        w(f"$${tex} = {_tex(getattr(der, name))}$$\n\n")
    w("At e_p = 0, θ = 0, ω = 0 with the parameters above:\n\n")
    w(f"$$\\kappa = {_fmt_matrix(data['kappa_at_origin'])}, \\quad Z = {_fmt_matrix(data['Z_at_origin'])}, "
      f"\\quad E_1 = {_fmt_matrix(data['E1_at_origin'])}, \\quad \\det\\kappa = {data['det_kappa_at_origin']:.6g}$$\n\n")
    w("## Singularity of κ\n")
    det0 = der.det_kappa.subs({D.L: 0})
    w(f"- Literal mode L = 0: det κ = ${_tex(det0)}$, zero on the whole line e_p1 = 0 — including "
      "the reference itself (e_p = 0). κ⁻¹, E and Z⁻¹ do not exist there: the paper's design cannot "
      "be evaluated at its own goal.\n")
    detL = der.det_kappa.subs(nv)
    w(f"- Tracked point ahead of M (L = {params.L:g} m): det κ = ${_tex(sp.nsimplify(detL))}$ "
      f"= {data['det_kappa_at_origin']:.6g} at e_p = 0; singular only on e_p1 = −L, i.e. when the "
      f"target lies {params.L:g} m behind P along the heading (at M's lateral line). The simulator "
      "stops with status `singular_kappa` when |det κ| falls below a threshold.\n\n")
    w("## Deviations from the paper\n")
    for title, text in DEVIATIONS:
        w(f"- **{title}.** {text}\n")
    return "".join(o)


def _benchmark_problem(params: WMRParams) -> str:
    if params.L == 0:
        # literal mode: κ, hence Z = κM⁻¹ and the LQR design at x = 0, do not exist
        return ("# The benchmark problem\n\nNot defined for L = 0 (the paper's literal mode): "
                "det κ = −r² e_p1/(2b) vanishes on the reference, so Z = κ M⁻¹ and the "
                "linearization at x = 0 used by the LQR/NMPC references do not exist. See "
                "wmr_model.md, 'Singularity of κ'.\n")
    from wmr_symbolic.studies.compare_report import benchmark_problem_markdown
    return benchmark_problem_markdown(params)


def critic_laws_markdown(params: WMRParams) -> str:
    """The critic update law of each controller preset, as the ADP engine builds it.

    The text comes from :attr:`wmr_symbolic.engines.adp.OnlineADP.law_markdown` of the engine
    that the closed loop of each preset uses (``line_nominal`` with ``params``), so it cannot
    describe a law other than the one simulated.
    """
    from wmr_symbolic.robot.control import controller_parts
    from wmr_symbolic.robot.scenarios import BUILTIN, PRESETS, with_preset
    lines = ["# Critic update laws of the controller presets", "",
             "Policy (19) is the same for every preset: u_r = −½ R⁻¹ g_uᵀ Φ_xᵀ W. The presets "
             "differ in the update law of W (``wmr simulate --preset NAME``, TOML key "
             "``preset``; see `wmr_symbolic/robot/scenarios.py`).", ""]
    base = replace(BUILTIN["line_nominal"], params=params)
    for name, (description, changes) in PRESETS.items():
        # the law only: zero initial weights of the preset's basis (a designed critic's default
        # would run its offline design, which needs a stabilisable linearisation; the law is
        # written for any parameters)
        critic = changes.get("critic", base.controller.critic)
        cfg = with_preset(replace(base, controller=replace(base.controller, critic=critic),
                                  W0=(0.0,) * critic.n_weights), name)
        adp, _ = controller_parts(cfg)
        lines += [f"## `{name}`: {description}", "", adp.law_markdown.strip(), ""]
    return "\n".join(lines) + "\n"


def load_params(path=None) -> WMRParams:
    """The robot parameters: Table 1 defaults, or a TOML file of ``WMRParams`` fields.

    Parameters
    ----------
    path : str or os.PathLike, optional
        TOML file with top-level keys named as the fields of ``WMRParams`` (all optional).

    Raises
    ------
    ConfigError
        If the file is missing, malformed or has an unknown key.
    """
    return WMRParams.from_toml(path) if path else WMRParams()


def _derivation_texts(params: WMRParams) -> dict:
    """File name -> content of the documents of :func:`write_derivations`."""
    digest = inputs_hash({"params": params.as_dict(), "command": COMMAND})
    data = model_data(params)
    data.update({"_keys": MODEL_JSON_KEYS, "_generated_by": COMMAND, "_inputs_sha256": digest})
    return {"wmr_model.md": markdown(params, digest),
            "model.json": json_text(data),
            "benchmark_problem.md": commented_header(COMMAND, digest, "md")
            + _benchmark_problem(params),
            "critic_laws.md": commented_header(COMMAND, digest, "md")
            + critic_laws_markdown(params)}


def write_derivations(*, out_dir, params: WMRParams | None = None, cache=None) -> list[str]:
    """Write ``wmr_model.md``, ``model.json``, ``benchmark_problem.md`` and ``critic_laws.md``
    into ``out_dir`` (all or nothing).

    Parameters
    ----------
    out_dir : path-like
    params : WMRParams, optional
        Default: Table 1.
    cache : wmr_symbolic.core.cache.ResultCache, optional
        Keep the documents there and write the stored ones when the parameters, the package's
        source (every file: :func:`~wmr_symbolic.core.cache.tree_source_hash`) and the versions
        of sympy, CasADi and NumPy are those they were derived with (the sympy derivation takes
        seconds); the files are the same either way.
    """
    from wmr_symbolic.core.cache import check_cache
    check_cache(cache, "cache")
    params = params or WMRParams()
    texts = None
    if cache is not None:
        import casadi as ca
        import numpy as np

        import wmr_symbolic
        from wmr_symbolic.core.cache import tree_source_hash
        inputs = {"params": params.as_dict(), "command": COMMAND,
                  "source": tree_source_hash(wmr_symbolic),
                  "versions": {"sympy": sp.__version__, "casadi": ca.__version__,
                               "numpy": np.__version__}}
        texts = cache.get("derivations", inputs)
    if texts is None:
        texts = _derivation_texts(params)
        if cache is not None:
            cache.put("derivations", inputs, texts)
    with staged_output(out_dir) as stage:
        for name in ("wmr_model.md", "benchmark_problem.md", "model.json", "critic_laws.md"):
            stage.write_text(name, texts[name])
    return ["wmr_model.md", "model.json", "benchmark_problem.md", "critic_laws.md"]
