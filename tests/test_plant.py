import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from mjx_gap.plant import PlantParams, action_to_refs, inner_loop, rate_filter_matrices


@pytest.mark.parametrize("p", [PlantParams.nominal(), PlantParams.revised()])
def test_discretisation_matches_scipy_expm(p):
    dt = 1e-3
    loop = inner_loop(p, dt)
    a, b = rate_filter_matrices(p)
    ad = scipy.linalg.expm(a * dt)
    bd = np.linalg.solve(a, (ad - np.eye(2)) @ b)[:, 0]  # ZOH input matrix A^-1 (Ad - I) B
    np.testing.assert_allclose(loop.ad, ad, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(loop.bd, bd, rtol=1e-8, atol=1e-10)
    assert loop.thrust_decay == pytest.approx(np.exp(-dt / p.tau_thrust), rel=1e-12)


@pytest.mark.parametrize("p", [PlantParams.nominal(), PlantParams.revised()])
def test_inner_loop_matches_ode_and_step_response(p):
    dt, steps = 1e-3, 400
    loop = inner_loop(p, dt)
    ref = np.array([1.0, -2.0, 0.5])
    rd, r, t = np.zeros(3), np.zeros(3), 0.0
    rates, thrusts = [], []
    for _ in range(steps):
        rd, r, t = loop.step(rd, r, t, ref, 20.0)
        rates.append(np.asarray(r))
        thrusts.append(float(t))
    a, b = rate_filter_matrices(p)
    sol = solve_ivp(
        lambda _, x: a @ x + b[:, 0] * ref[0],
        (0, steps * dt),
        [0.0, 0.0],
        t_eval=dt * np.arange(1, steps + 1),
        rtol=1e-10,
        atol=1e-12,
    )
    np.testing.assert_allclose(np.array(rates)[:, 0], sol.y[1], atol=1e-5)
    np.testing.assert_allclose(rates[-1], p.k_rate * ref, rtol=1e-3)  # DC gain K
    th = np.array(thrusts)
    n = np.arange(1, steps + 1)
    np.testing.assert_allclose(th, 20.0 * (1 - np.exp(-n * dt / p.tau_thrust)), rtol=1e-5)
    first = int(np.argmax(th >= 20.0 * (1 - np.exp(-1.0))))  # 63 % reached at the first step >= τ
    assert (first + 1) * dt >= p.tau_thrust - 1e-9 and first * dt < p.tau_thrust


def test_action_mapping_and_hover(params):
    t, w = action_to_refs(params, np.array([-1.0, 1.0, -1.0, 0.5]))
    assert t == 0.0 and np.allclose(w, [10.0, -10.0, 5.0])
    t, _ = action_to_refs(params, params.hover_action)
    assert t == pytest.approx(params.mass * 9.81, rel=1e-6)


def test_bad_params():
    with pytest.raises(ValueError, match="mass"):
        PlantParams(mass=-1.0)
    with pytest.raises(ValueError, match="tau_thrust"):
        PlantParams(tau_thrust=float("nan"))
