"""Models written in Python through the library's runtime-sized DDP (appendix, eqs. 9-14):
a Python-defined LQR against the Riccati solution, and the errors of bad models."""

import numpy as np
import pytest

import ihmpc


def lqr_problem(nx=4, nu=2, seed=3):
    rng = np.random.default_rng(seed)
    m = rng.standard_normal((nx, nx))
    a = m * (0.95 / np.linalg.norm(m, 2))
    b = rng.standard_normal((nx, nu)) / np.sqrt(nx)
    q, r, qf = np.eye(nx), 0.1 * np.eye(nu), np.eye(nx)
    return a, b, q, r, qf


def riccati_controls(a, b, q, r, qf, x0, horizon):
    p = qf
    gains = []
    for _ in range(horizon):
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ k)
        p = 0.5 * (p + p.T)
        gains.append(k)
    gains.reverse()
    x, us = x0, []
    for k in gains:
        u = -k @ x
        us.append(u)
        x = a @ x + b @ u
    return np.array(us)


@pytest.mark.parametrize("second_order", [False, True])
def test_python_lqr_equals_riccati(second_order):
    a, b, q, r, qf = lqr_problem()
    model = ihmpc.Model(
        4,
        2,
        step=lambda x, u: a @ x + b @ u,
        cost=lambda x, u: 0.5 * x @ q @ x + 0.5 * u @ r @ u,
        terminal=lambda x: 0.5 * x @ qf @ x,
    )
    x0 = np.array([1.0, -0.5, 0.3, 0.8])
    horizon = 30
    out = ihmpc.ddp(model, x0, np.zeros((horizon, 2)), max_iterations=20, second_order=second_order)
    reference = riccati_controls(a, b, q, r, qf, x0, horizon)
    assert out["controls"].shape == (horizon, 2)
    assert out["states"].shape == (horizon + 1, 4)
    assert out["gains"].shape == (horizon, 2, 4)
    # Derivatives by central differences of Python functions: exact to rounding for the
    # gradients of a quadratic, about 1e-8 for its Hessians.
    err = np.abs(out["controls"] - reference).max()
    assert err <= 1e-7 * max(1.0, np.abs(reference).max()), err
    assert out["cost"] < out["initial_cost"]
    x = x0
    for t, u in enumerate(out["controls"]):
        assert np.allclose(out["states"][t], x, atol=1e-12)
        x = a @ x + b @ u


def test_jacobians_callable_spares_the_step():
    """With a ``jacobians`` callable, DDP's linearisation calls it alone: its nominal next
    states are the rollout's, so one iLQR iteration on an LQR (whose full step is accepted at
    once) steps the model twice per stage (the initial rollout, the line search's) and asks for
    the Jacobians once per stage."""
    a, b, q, r, qf = lqr_problem()
    calls = {"step": 0, "jacobians": 0}

    def step(x, u):
        calls["step"] += 1
        return a @ x + b @ u

    def jacobians(x, u):
        calls["jacobians"] += 1
        return a, b

    model = ihmpc.Model(
        4,
        2,
        step=step,
        cost=lambda x, u: 0.5 * x @ q @ x + 0.5 * u @ r @ u,
        terminal=lambda x: 0.5 * x @ qf @ x,
        jacobians=jacobians,
    )
    x0 = np.array([1.0, -0.5, 0.3, 0.8])
    horizon = 30
    out = ihmpc.ddp(model, x0, np.zeros((horizon, 2)), max_iterations=1)
    assert calls == {"step": 2 * horizon, "jacobians": horizon}, calls
    reference = riccati_controls(a, b, q, r, qf, x0, horizon)
    assert np.abs(out["controls"] - reference).max() <= 1e-7 * max(1.0, np.abs(reference).max())


def test_jacobians_of_all_stages_in_one_call():
    """With ``jacobians_all`` alone, DDP's linearisation asks for every stage's Jacobians in
    one call (shapes (T, nx) and (T, nu) in, (T, nx, nx) and (T, nx, nu) out), and one iLQR
    iteration on an LQR gives the Riccati controls; a result of the wrong shape is a
    ValueError naming the callable."""
    a, b, q, r, qf = lqr_problem()
    calls = []

    def jacobians_all(xs, us):
        calls.append((xs.shape, us.shape))
        t = len(xs)
        return np.broadcast_to(a, (t, 4, 4)), np.broadcast_to(b, (t, 4, 2))

    def model_with(all_jacobians):
        return ihmpc.Model(
            4,
            2,
            step=lambda x, u: a @ x + b @ u,
            cost=lambda x, u: 0.5 * x @ q @ x + 0.5 * u @ r @ u,
            terminal=lambda x: 0.5 * x @ qf @ x,
            jacobians_all=all_jacobians,
        )

    model = model_with(jacobians_all)
    assert model.has_jacobians
    x0 = np.array([1.0, -0.5, 0.3, 0.8])
    horizon = 30
    out = ihmpc.ddp(model, x0, np.zeros((horizon, 2)), max_iterations=1)
    assert calls == [((horizon, 4), (horizon, 2))], calls
    reference = riccati_controls(a, b, q, r, qf, x0, horizon)
    assert np.abs(out["controls"] - reference).max() <= 1e-7 * max(1.0, np.abs(reference).max())
    wrong = model_with(lambda xs, us: (np.zeros((len(xs), 4, 4)), np.zeros((len(xs), 2, 4))))
    with pytest.raises(ValueError, match=r"jacobians_all\(xs, us\): fus"):
        ihmpc.ddp(wrong, x0, np.zeros((horizon, 2)), max_iterations=1)


def test_model_errors_name_the_argument():
    with pytest.raises(ValueError, match="nx"):
        ihmpc.Model(0, 1, step=lambda x, u: x, cost=lambda x, u: 0.0)
    with pytest.raises(ValueError, match="step"):
        ihmpc.Model(2, 1, step=3, cost=lambda x, u: 0.0)
    model = ihmpc.Model(2, 1, step=lambda x, u: x + u[0], cost=lambda x, u: float(x @ x))
    with pytest.raises(ValueError, match="x0"):
        ihmpc.ddp(model, np.zeros(3), np.zeros((5, 1)))
    with pytest.raises(ValueError, match=r"x0\[1\]"):
        ihmpc.ddp(model, np.array([0.0, np.nan]), np.zeros((5, 1)))
    with pytest.raises(ValueError, match="controls"):
        ihmpc.ddp(model, np.zeros(2), np.zeros((5, 2)))
    wrong = ihmpc.Model(2, 1, step=lambda x, u: np.zeros(3), cost=lambda x, u: 0.0)
    with pytest.raises(ValueError, match=r"step\(x, u\)"):
        ihmpc.ddp(wrong, np.zeros(2), np.zeros((5, 1)))

    def boom(x, u):
        raise RuntimeError("the model broke")

    # An exception raised by a callable is raised again unchanged.
    failing = ihmpc.Model(2, 1, step=lambda x, u: x, cost=boom)
    with pytest.raises(RuntimeError, match="^the model broke"):
        ihmpc.ddp(failing, np.zeros(2), np.zeros((5, 1)))
