"""The looped export form of the Bellman-error extrapolation (engines.extrapolation,
studies.c_export.looped_controller_function): the same numbers as the simulator's SX form, one
body per point in a loop."""

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import ParameterError
from wmr_symbolic.engines.extrapolation import ExtrapolationSettings, looped_extrapolation_rate
from wmr_symbolic.studies import c_export


@pytest.fixture(scope="module")
def learned():
    return c_export.variant_loops({"learned": c_export.default_variants(None)["learned"]})[
        "learned"]


def _rel(a, b):
    a, b = np.array(a, dtype=float).ravel(), np.array(b, dtype=float).ravel()
    return np.abs(a - b).max() / max(np.abs(a).max(), 1e-300)


def test_looped_rate_equals_the_sx_rate(learned):
    adp = learned.adp
    F = looped_extrapolation_rate(adp.settings.extrapolation, system=adp.system,
                                  bellman_error_f=adp.bellman_error_f)
    assert F.is_a("MXFunction") and list(F.name_in()) == list(adp.extrapolation_rate.name_in())
    rng = np.random.default_rng(3)
    W0 = np.array(learned.config.W0)
    errs = []
    for _ in range(200):
        x, W, w = rng.uniform(-0.3, 0.3, 4), W0 + rng.uniform(-1, 1, W0.size), rng.uniform(-1, 1)
        ref = adp.extrapolation_rate(x, W, w)
        assert np.abs(np.array(ref)).max() > 1e-3          # a rate to compare, not zeros
        errs.append(_rel(ref, F(x, W, w)))
    # the same sums, another factorisation (LDL' instead of Cholesky): rounding only
    assert max(errs) < 1e-11, max(errs)


def test_looped_rate_has_one_body_in_a_loop(learned, tmp_path):
    adp = learned.adp
    P = len(adp.extrapolation_points)
    F = looped_extrapolation_rate(adp.settings.extrapolation, system=adp.system,
                                  bellman_error_f=adp.bellman_error_f, name="wmr_rate")
    cg = ca.CodeGenerator("looped.c", {"with_header": False})
    cg.add(F)
    text = cg.dump()
    assert f"for (i=0; i<{P}; ++i)" in text
    sx = ca.CodeGenerator("unrolled.c", {"with_header": False})
    sx.add(ca.Function("wmr_rate", adp.extrapolation_rate.sx_in(),
                       adp.extrapolation_rate.call(adp.extrapolation_rate.sx_in()),
                       ["x", "W", "omega"], ["W_dot_ext"], {"cse": True}))
    # one body instead of P: the generated text is a fraction of the unrolled one
    assert 5 * len(text.splitlines()) < len(sx.dump().splitlines())


def test_looped_rate_gradient_gain_equals_the_sx_rate(learned):
    from wmr_symbolic.engines.adp import OnlineADP
    from dataclasses import replace
    adp = learned.adp
    ext = replace(adp.settings.extrapolation, gain="gradient")
    grad = OnlineADP(system=adp.system, basis=adp.basis,
                     settings=replace(adp.settings, extrapolation=ext))
    F = looped_extrapolation_rate(ext, system=adp.system, bellman_error_f=grad.bellman_error_f)
    rng = np.random.default_rng(4)
    for _ in range(50):
        x, W, w = rng.uniform(-0.3, 0.3, 4), rng.uniform(-2, 2, 10), rng.uniform(-1, 1)
        assert _rel(grad.extrapolation_rate(x, W, w), F(x, W, w)) < 1e-12


def test_looped_rate_refuses_what_it_does_not_cover(learned):
    adp = learned.adp
    with pytest.raises(ParameterError, match="offsets"):
        looped_extrapolation_rate(ExtrapolationSettings(region=None, offsets=np.eye(4) * 0.1),
                                  system=adp.system, bellman_error_f=adp.bellman_error_f)
    with pytest.raises(ParameterError, match="at least 2"):
        looped_extrapolation_rate(ExtrapolationSettings(region=None, points=np.zeros((1, 4))),
                                  system=adp.system, bellman_error_f=adp.bellman_error_f)


def test_looped_controller_equals_the_simulator_controller(learned):
    assert c_export.looped_form(learned)
    step = c_export.looped_controller_function(learned, name="wmr_learned_controller_step")
    ctrl = learned.controller
    assert list(step.name_in()) == list(ctrl.name_in())
    assert list(step.name_out()) == list(ctrl.name_out())
    update = c_export.controller_update_function(learned, name="wmr_learned_controller_update",
                                                 controller=step)
    update_sx = c_export.controller_update_function(learned, name="u")
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(100):
        args = [np.r_[rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.5, 0.5), rng.uniform(-1, 1, 3),
                      rng.uniform(-10, 10, 2)],
                np.r_[rng.uniform(0.25, 0.35), rng.uniform(-0.05, 0.05), rng.uniform(-1, 1, 4)],
                rng.uniform(-2, 2, 10), rng.uniform(-5, 5, 2), rng.uniform(0, 30)]
        for a, b in zip(ctrl.call(args), step.call(args)):
            worst = max(worst, _rel(a, b))
        for a, b in zip(update_sx.call(args + [1e-3, 100.0]), update.call(args + [1e-3, 100.0])):
            worst = max(worst, _rel(a, b))
    assert worst < 1e-11, worst


def test_looped_form_needs_a_learning_controller():
    loop = c_export.export_loop(None)              # the paper's law (18): nothing to loop over
    assert not c_export.looped_form(loop)
    with pytest.raises(c_export.codegen.CodegenError):
        c_export.looped_controller_function(loop, name="wmr_controller_step")
