"""The one fixed-step integrator (wmr_symbolic.engines.integrate): RK4 step and quadrature."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.engines.integrate import rk4_quadrature, rk4_step


def test_one_step_of_a_linear_system_is_the_fourth_order_taylor_polynomial():
    A = np.array([[0.0, 1.0], [-4.0, -0.3]])
    x0, h = np.array([0.7, -0.2]), 0.05
    x1, out = rk4_step(lambda x: A @ x, x0, h)
    M = h * A
    taylor = np.eye(2) + M + M @ M / 2 + M @ M @ M / 6 + M @ M @ M @ M / 24
    np.testing.assert_allclose(x1, taylor @ x0, rtol=1e-14, atol=1e-16)
    assert out == ()


def test_stage_times_stage_arguments_and_first_stage_outputs():
    calls = []

    def rhs(x, t, c, s):
        calls.append((t, c, s))
        return -x, 10 * t, s

    x1, outs = rk4_step(rhs, 1.0, 0.1, t=2.0, args=("held",),
                        stage_args=(("start",), ("middle",), ("end",)))
    assert [c[0] for c in calls] == pytest.approx([2.0, 2.05, 2.05, 2.1])
    assert [c[1:] for c in calls] == [("held", "start"), ("held", "middle"), ("held", "middle"),
                                      ("held", "end")]
    assert outs == (20.0, "start")
    assert x1 == pytest.approx(np.exp(-0.1), rel=1e-6)
    with pytest.raises(WMRTypeError, match="stage_args: expected three sequences"):
        rk4_step(rhs, 1.0, 0.1, t=0.0, stage_args=((), ()))


def test_state_in_parts_is_the_stacked_state():
    def f(x, W, t):
        return ca.vertcat(x[1], -ca.sin(x[0]) + W[0] * ca.cos(t)), ca.vertcat(x[0] * W[1], -W[0])

    x, W, t, dt = ca.SX.sym("x", 2), ca.SX.sym("W", 2), ca.SX.sym("t"), ca.SX.sym("dt")
    (xn, Wn), (extra,) = rk4_step(lambda s, ts: (*f(s[0], s[1], ts), s[0][0] * 3), (x, W), dt, t=t)
    z = ca.SX.sym("z", 4)
    zn, _ = rk4_step(lambda zz, ts: ca.vertcat(*f(zz[0:2], zz[2:4], ts)), z, dt, t=t)
    parts = ca.Function("parts", [x, W, t, dt], [ca.vertcat(xn, Wn), extra])
    whole = ca.Function("whole", [z, t, dt], [zn])
    v, tv, hv = [0.3, -0.1, 0.5, 0.2], 0.4, 0.01
    np.testing.assert_array_equal(np.array(parts(v[:2], v[2:], tv, hv)[0]),
                                  np.array(whole(v, tv, hv)))
    assert float(parts(v[:2], v[2:], tv, hv)[1]) == 0.3 * 3   # extra output at the start
    with pytest.raises(WMRTypeError, match="derivatives of the 2 state parts"):
        rk4_step(lambda s: s[0], (x, W), dt)


def test_the_step_is_the_written_out_expression_graph():
    """The same graph as ``x + dt/6*(k1 + 2*k2 + 2*k3 + k4)`` written out (what keeps every
    loop built on it bit for bit the same), for one state and for a state in parts."""
    x, W, t, dt = ca.SX.sym("x", 3), ca.SX.sym("W", 2), ca.SX.sym("t"), ca.SX.sym("dt")
    F = ca.Function("F", [x, W, t], [ca.sin(x) * W[0] + t, W * ca.sumsqr(x)])
    z = ca.vertcat(x, W)

    def G(zz, tt):
        return ca.vertcat(*F(zz[0:3], zz[3:5], tt))

    k1 = G(z, t)
    k2 = G(z + dt / 2 * k1, t + dt / 2)
    k3 = G(z + dt / 2 * k2, t + dt / 2)
    k4 = G(z + dt * k3, t + dt)
    want = ca.Function("s", [z, t, dt], [z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    got = ca.Function("s", [z, t, dt], [rk4_step(G, z, dt, t=t)[0]])
    assert got.serialize() == want.serialize()
    a1, b1 = F(x, W, t)
    a2, b2 = F(x + dt / 2 * a1, W + dt / 2 * b1, t + dt / 2)
    a3, b3 = F(x + dt / 2 * a2, W + dt / 2 * b2, t + dt / 2)
    a4, b4 = F(x + dt * a3, W + dt * b3, t + dt)
    want = ca.Function("p", [x, W, t, dt], [x + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4),
                                            W + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)])
    (xn, Wn), _ = rk4_step(lambda s, ts: F(s[0], s[1], ts), (x, W), dt, t=t)
    assert ca.Function("p", [x, W, t, dt], [xn, Wn]).serialize() == want.serialize()


def test_quadrature_integrates_the_running_cost_with_the_state():
    """x' = 1, l = x^2 from x(0) = 0: RK4 is exact for the cubic integral dt^3/3."""
    x = ca.SX.sym("x")
    xf, q = rk4_quadrature(lambda xx: (ca.DM(1.0), xx ** 2), x, dt=0.6, substeps=3)
    f = ca.Function("f", [x], [xf, q])
    xv, qv = (float(v) for v in f(0.0))
    assert xv == pytest.approx(0.6, rel=1e-15)
    assert qv == pytest.approx(0.6 ** 3 / 3, rel=1e-14)
