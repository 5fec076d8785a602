"""The pipeline on a model written in Python: a pendulum driven against the friction of its
hinge to turn at one turn per second (the crate doc-test of `ihmpc`, crates/ihmpc/src/lib.rs),
through its limit cycle (§III-B), its value models (§VI) and IHMPC in closed loop (§V); exact
derivatives from Python against central differences; and the errors of bad arguments."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

import ihmpc

TAU = 2 * math.pi
H = 0.02  # control step (s)
N = 50  # points of the cycle: one turn per N H = 1 s
RATE = TAU / (N * H)
G, FRICTION, SUBSTEPS = 9.81, 0.5, 10


def step(x, u):
    """State (angle, rate), control: the torque; semi-implicit Euler in 10 substeps."""
    q, v, w = float(x[0]), float(x[1]), float(u[0])
    dt = H / SUBSTEPS
    for _ in range(SUBSTEPS):
        v += dt * (-G * math.sin(q) - FRICTION * v + w)
        q += dt * v
    return [q, v]


def cost(x, u):
    """Turn at RATE with small torques; independent of the angle."""
    d = x[1] - RATE
    return H * (d * d + 0.01 * u[0] * u[0])


def jacobians(x, u):
    """The exact derivatives `(fx, fu)` of `step`, carried through its substeps."""
    q, v, w = float(x[0]), float(x[1]), float(u[0])
    dt = H / SUBSTEPS
    # The derivatives of q and of v with respect to (q0, v0, u).
    qq, qv, qu, vq, vv, vu = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0
    for _ in range(SUBSTEPS):
        c = -G * math.cos(q)
        vq, vv, vu = (
            vq + dt * (c * qq - FRICTION * vq),
            vv + dt * (c * qv - FRICTION * vv),
            vu + dt * (c * qu - FRICTION * vu + 1.0),
        )
        v += dt * (-G * math.sin(q) - FRICTION * v + w)
        qq, qv, qu = qq + dt * vq, qv + dt * vv, qu + dt * vu
        q += dt * v
    return np.array([[qq, qv], [vq, vv]]), np.array([[qu], [vu]])


def cost_derivatives(x, u):
    lx = np.array([0.0, 2 * H * (x[1] - RATE)])
    lu = np.array([2 * H * 0.01 * u[0]])
    lxx = np.array([[0.0, 0.0], [0.0, 2 * H]])
    return lx, lu, lxx, np.array([[2 * H * 0.01]]), np.zeros((1, 2))


def ring():
    """The pendulum turning at a constant rate, 50 states over one turn."""
    return np.array([[TAU * i / N, RATE] for i in range(N)])


@pytest.fixture(scope="module")
def pendulum() -> ihmpc.Model:
    return ihmpc.Model(2, 1, step, cost)


@pytest.fixture(scope="module")
def exact_pendulum() -> ihmpc.Model:
    return ihmpc.Model(2, 1, step, cost, jacobians=jacobians, cost_derivatives=cost_derivatives)


@pytest.fixture(scope="module")
def cycle(pendulum) -> ihmpc.Cycle:
    return ihmpc.optimize_cycle(pendulum, ring(), shift=[TAU, 0.0], closure="fixed")


def test_the_limit_cycle_of_a_python_pendulum(cycle):
    assert cycle.max_dynamics_residual < 1e-6
    assert cycle.states.shape == (N, 2) and cycle.controls.shape == (N, 1) and len(cycle) == N
    np.testing.assert_array_equal(cycle.shift, [TAU, 0.0])
    assert cycle.costs.shape == (N,) and cycle.residuals.shape == (N, 2)
    assert cycle.average_cost == pytest.approx(cycle.costs.mean(), rel=1e-12)
    report = cycle.report
    assert report["stop"] == "residual_tolerance" and report["stages"] == len(report["stage_reports"])
    assert report["seconds"] > 0 and report["stage_reports"][-1]["max_dynamics_residual"] < 1e-6
    # The residuals are those of the model: x(i+1) - f(x(i), u(i)).
    nxt = np.vstack([cycle.states[1:], cycle.states[:1] + cycle.shift])
    got = np.array([step(x, u) for x, u in zip(cycle.states, cycle.controls)])
    np.testing.assert_allclose(nxt - got, cycle.residuals, atol=1e-12)
    # The cycle turns once, forward, at one turn per second on average, pumped against the
    # friction by a positive torque (the pendulum slows going up, speeds up coming down).
    assert np.all(np.diff(cycle.states[:, 0]) > 0)
    assert cycle.states[:, 1].mean() == pytest.approx(RATE, rel=0.02)
    assert cycle.controls.mean() == pytest.approx(FRICTION * RATE, rel=0.05)
    # The numbers of the same pipeline in Rust (the crate doc-test's pendulum). The same
    # arithmetic in the same order gives the same bits (hence `d * d` in `cost`: `** 2` is
    # `pow`, which may round differently from a product); another libm's last bits move the
    # optimum along the ring's flat direction by up to about 1e-6.
    assert cycle.average_cost == pytest.approx(RUST_AVERAGE_COST, rel=1e-10)
    np.testing.assert_allclose(cycle.states[[0, 12, 25, 37]], RUST_STATES, rtol=0, atol=1e-5)


def test_exact_derivatives_from_python_give_the_same_cycle(cycle, exact_pendulum, pendulum):
    assert exact_pendulum.has_jacobians and exact_pendulum.has_cost_derivatives
    assert not pendulum.has_jacobians
    x, u = cycle.states[7], cycle.controls[7]
    fx, fu = jacobians(x, u)
    eps = 1e-6
    num = np.column_stack([(np.subtract(step(x + eps * e, u), step(x - eps * e, u))) / (2 * eps) for e in np.eye(2)])
    np.testing.assert_allclose(fx, num, atol=1e-8)
    exact = ihmpc.optimize_cycle(exact_pendulum, ring(), shift=[TAU, 0.0], closure="fixed")
    assert exact.max_dynamics_residual < 1e-6
    # The same cycle: the same closed curve to 1e-7 (the rate at the same angle), its states
    # to about 1e-6 (where the two optimisations stop along the ring's slide around itself, to
    # which the objective is flat to second order; states d apart need torques d / h apart),
    # its cost to rounding.
    angles = np.append(cycle.states[:, 0], cycle.states[0, 0] + TAU)
    rates = np.append(cycle.states[:, 1], cycle.states[0, 1])
    np.testing.assert_allclose(np.interp(exact.states[:, 0], angles, rates), exact.states[:, 1], rtol=0, atol=1e-7)
    np.testing.assert_allclose(exact.states, cycle.states, rtol=0, atol=2e-6)
    np.testing.assert_allclose(exact.controls, cycle.controls, rtol=0, atol=2e-6 / H)
    assert exact.average_cost == pytest.approx(cycle.average_cost, rel=1e-12)


def test_warm_starts_and_a_free_shift(cycle, pendulum, exact_pendulum):
    # From the cycle and its controls at the last penalty weight: nothing to change.
    again = ihmpc.optimize_cycle(
        pendulum, cycle.states, shift=cycle.shift, closure="fixed", lambdas=[1e8], controls=cycle.controls
    )
    assert again.report["stages"] == 1
    np.testing.assert_allclose(again.states, cycle.states, rtol=0, atol=1e-9)
    # The shift of the angle optimised with the ring: a few iterations already find a cheaper
    # cycle, turning a little faster than one turn per second; the rate's shift stays zero.
    free = ihmpc.optimize_cycle(
        exact_pendulum, cycle.states, shift=cycle.shift, closure=[0], lambdas=[1e8], controls=cycle.controls, max_iterations=20
    )
    assert free.shift[1] == 0.0 and TAU < free.shift[0] < 1.01 * TAU
    assert free.average_cost < cycle.average_cost and free.max_dynamics_residual < 1e-6


def test_value_models_and_ihmpc_in_closed_loop_reach_the_cycle(cycle, pendulum):
    value = ihmpc.fit_value(pendulum, cycle, periodic=[0])
    n = len(value)
    assert value.v.shape == (n,) and value.vx.shape == (n, 2) and value.vxx.shape == (n, 2, 2)
    assert value.gains.shape == (n, 1, 2) and value.periodic == [0] and value.invariant == []
    report = value.report
    assert report["least_squares"]["converged"], report
    assert report["least_squares"]["relative_mismatch"] <= report["backward"]["relative_mismatch"] + 1e-12
    assert abs(value.v.sum()) < 1e-9 and value.average_cost == pytest.approx(cycle.average_cost)
    # The value is a bowl around the cycle: positive semi-definite Hessians.
    assert np.all(np.linalg.eigvalsh(value.vxx) > -1e-9)
    # A state a full turn away is the same pose (the angle is periodic).
    x = cycle.states[10] + [0.01, -0.02]
    assert value.nearest(x + [TAU, 0.0]) == value.nearest(x) == 10
    assert value.evaluate(x + [TAU, 0.0]) == pytest.approx(value.evaluate(x), abs=1e-12)
    np.testing.assert_allclose(value.linear_feedback(cycle.states[10]), cycle.controls[10], atol=1e-9)

    # IHMPC (§V), horizon 10 (full DDP, at most 5 iterations per step), in closed loop for 4 s
    # from rest.
    planner = ihmpc.IhmpcPlanner(pendulum, value, horizon=10)
    run = ihmpc.closed_loop_model(planner, pendulum, [0.0, 0.0], 200)
    s = run["states"]
    assert s.shape == (201, 2) and run["controls"].shape == (200, 1) and run["diverged_at"] is None
    assert run["failed_plans"] == 0 and run["plan_seconds"].shape == (200,)
    assert np.all((1 <= run["iterations"]) & (run["iterations"] <= 5))
    # The last second: one turn.
    turns = (s[200, 0] - s[150, 0]) / TAU
    assert abs(turns - 1.0) < 0.05, turns


def test_the_planner_contract_and_model_error(cycle, exact_pendulum):
    value = ihmpc.fit_value(exact_pendulum, cycle, periodic=[0], least_squares=False)
    assert value.report["least_squares"] is None
    planner = ihmpc.IhmpcPlanner(exact_pendulum, value, horizon=8, restart_every_step=True, second_order=False)
    assert (planner.horizon, planner.terminal, planner.restart_every_step) == (8, "value", True)
    x = cycle.states[3]
    stats = planner.plan(x)
    for key in ("cost", "initial_cost", "iterations", "accepted", "stop", "stop_meaning", "phase", "plan_seconds"):
        assert key in stats, key
    assert 1 <= stats["iterations"] <= 5
    assert planner.plan_states.shape == (9, 2) and planner.plan_controls.shape == (8, 1)
    assert planner.plan_gains.shape == (8, 1, 2)
    np.testing.assert_array_equal(planner.plan_states[0], x)
    # On the cycle the plan follows the cycle.
    np.testing.assert_allclose(planner.action(x), cycle.controls[3], atol=0.05)
    np.testing.assert_allclose(planner.plan_controls[:, 0], cycle.controls[3:11, 0], atol=0.05)
    # Bounded torques: the plan and the policy stay within them.
    weak = ihmpc.IhmpcPlanner(exact_pendulum, value, bounds=([-2.0], [2.0]), second_order=False)
    run = ihmpc.closed_loop_model(weak, exact_pendulum, [0.0, 0.0], 20)
    assert np.all(np.abs(run["controls"]) <= 2.0) and np.abs(run["controls"]).max() == 2.0
    # A plant whose pendulum has twice the friction: the planner keeps it turning.
    def heavy_step(x, u):
        return step(x, [u[0] - FRICTION * x[1]])

    plant = ihmpc.Model(2, 1, heavy_step, cost)
    run = ihmpc.closed_loop_model(planner, plant, cycle.states[0], 100)
    s = run["states"]
    assert run["diverged_at"] is None
    assert abs((s[100, 0] - s[50, 0]) / TAU - 1.0) < 0.1
    # Plain MPC is the same planner without the terminal value (§IV).
    mpc = ihmpc.IhmpcPlanner(exact_pendulum, value, horizon=8, terminal="none", second_order=False)
    assert mpc.terminal == "none" and mpc.plan(x)["iterations"] >= 1


def test_arguments_are_checked_by_name(pendulum, cycle):
    def raises(kind, pattern, f, *args, **kwargs):
        with pytest.raises(kind, match=pattern):
            f(*args, **kwargs)

    oc = ihmpc.optimize_cycle
    raises(ValueError, r"^states: expected shape \(N, 2\) with 3 <= N", oc, pendulum, np.zeros((50, 3)))
    raises(ValueError, r"^states: expected shape", oc, pendulum, np.zeros((2, 2)))
    bad = ring()
    bad[4, 1] = np.nan
    raises(ValueError, r"^states\[4, 1\]: must be finite, got NaN", oc, pendulum, bad)
    raises(ValueError, r'^closure: must be "exact", "fixed" or a list', oc, pendulum, ring(), closure="periodic")
    raises(ValueError, r"^closure\[0\]: state coordinate 5 out of range", oc, pendulum, ring(), closure=[5])
    raises(ValueError, r"^closure\[1\]: coordinate 0 repeated", oc, pendulum, ring(), closure=[0, 0])
    raises(ValueError, r'^shift: must be zero \(or None\) for closure="exact"', oc, pendulum, ring(), shift=[TAU, 0])
    raises(ValueError, r"^shift\[0\]: must be zero on a coordinate", oc, pendulum, ring(), shift=[TAU, 0], closure=[1])
    raises(ValueError, r"^shift: expected shape \(2,\)", oc, pendulum, ring(), shift=[TAU])
    raises(ValueError, r"^weights\[1\]: must be positive", oc, pendulum, ring(), weights=[1.0, 0.0])
    raises(ValueError, r"^lambdas\[1\]: must be positive and finite", oc, pendulum, ring(), lambdas=[1.0, -1.0])
    raises(ValueError, r"^bounds: control 0: need lower <= upper", oc, pendulum, ring(), bounds=([1.0], [0.0]))
    raises(ValueError, r"^controls: expected shape \(50, 1\), got \(49, 1\)", oc, pendulum, ring(), controls=np.zeros((49, 1)))
    raises(ValueError, r"^max_iterations: must be between 1", oc, pendulum, ring(), max_iterations=0)

    fv = ihmpc.fit_value
    other = ihmpc.Model(3, 1, lambda x, u: x, lambda x, u: 0.0)
    raises(ValueError, r"^cycle: is a cycle of 2 states and 1 controls, the model has 3 and 1", fv, other, cycle)
    raises(ValueError, r"^periodic\[0\]: state coordinate 2 out of range", fv, pendulum, cycle, periodic=[2])
    raises(ValueError, r"^periodic\[0\]: coordinate 0 is also invariant", fv, pendulum, cycle, periodic=[0], invariant=[0])

    value = fv(pendulum, cycle, periodic=[0], least_squares=False)
    P = ihmpc.IhmpcPlanner
    raises(ValueError, r'^terminal: must be "value" or "none", got "lqr"', P, pendulum, value, terminal="lqr")
    raises(ValueError, r"^horizon: must be between 1", P, pendulum, value, horizon=0)
    raises(ValueError, r"^terminal_hessian_scale: must be finite and at least 1", P, pendulum, value, terminal_hessian_scale=0.5)
    raises(ValueError, r"^value: models a cycle of 2 states", P, other, value)
    raises(ValueError, r"^max_seconds: must be positive", P, pendulum, value, max_seconds=0.0)
    planner = P(pendulum, value)
    raises(ValueError, r"^x\[1\]: must be finite", planner.plan, [0.0, np.nan])
    raises(ValueError, r"^x: expected shape \(2,\)", planner.action, [0.0])
    cl = ihmpc.closed_loop_model
    raises(ValueError, r"^start\[0\]: must be finite, got NaN", cl, planner, pendulum, [np.nan, 0.0], 10)
    raises(ValueError, r"^steps: must be between 1", cl, planner, pendulum, [0.0, 0.0], 0)
    raises(ValueError, r"^plant: has 3 states and 1 controls", cl, planner, other, [0.0, 0.0], 10)


class ModelBroke(Exception):
    pass


def test_exceptions_and_bad_results_of_the_callables_propagate(cycle, pendulum):
    calls = {"n": 0}

    def failing_step(x, u):
        calls["n"] += 1
        if calls["n"] > 100:
            raise ModelBroke("the step broke at call 101")
        return step(x, u)

    broken = ihmpc.Model(2, 1, failing_step, cost)
    with pytest.raises(ModelBroke, match="^the step broke at call 101") as raised:
        ihmpc.optimize_cycle(broken, ring(), shift=[TAU, 0.0], closure="fixed")
    if sys.version_info >= (3, 11):
        assert raised.value.__notes__ == ["raised by the model's step(x, u)"]
    # The solve stopped at the exception: no call after it.
    assert calls["n"] == 101
    calls["n"] = -10**9
    value = ihmpc.fit_value(broken, cycle, periodic=[0], least_squares=False)
    planner = ihmpc.IhmpcPlanner(broken, value, horizon=5)
    calls["n"] = 50
    with pytest.raises(ModelBroke):
        for _ in range(10):
            planner.plan(cycle.states[0])
    calls["n"] = -10**9
    plant_calls = {"n": 0}

    def failing_plant(x, u):
        plant_calls["n"] += 1
        if plant_calls["n"] == 5:
            raise ZeroDivisionError("plant step 5")
        return step(x, u)

    with pytest.raises(ZeroDivisionError, match="plant step 5"):
        ihmpc.closed_loop_model(planner, ihmpc.Model(2, 1, failing_plant, cost), cycle.states[0], 20)
    assert plant_calls["n"] == 5

    wrong_jac = ihmpc.Model(2, 1, step, cost, jacobians=lambda x, u: (np.eye(2), np.zeros(2)))
    with pytest.raises(ValueError, match=r"^jacobians\(x, u\): fu: expected shape \(2, 1\), got \(2,\)"):
        ihmpc.optimize_cycle(wrong_jac, ring(), shift=[TAU, 0.0], closure="fixed")
    not_pair = ihmpc.Model(2, 1, step, cost, jacobians=lambda x, u: np.eye(2))
    with pytest.raises(TypeError, match=r"^jacobians\(x, u\): must return a tuple \(fx, fu\)"):
        ihmpc.fit_value(not_pair, cycle)
    wrong_lxx = ihmpc.Model(
        2, 1, step, cost, cost_derivatives=lambda x, u: (np.zeros(2), np.zeros(1), np.eye(3), np.eye(1), np.zeros((1, 2)))
    )
    with pytest.raises(ValueError, match=r"^cost_derivatives\(x, u\): lxx: expected shape \(2, 2\), got \(3, 3\)"):
        ihmpc.fit_value(wrong_lxx, cycle)
    not_float = ihmpc.Model(2, 1, step, lambda x, u: "cheap")
    with pytest.raises(TypeError, match=r"^cost\(x, u\): must return a float, got str"):
        ihmpc.optimize_cycle(not_float, ring(), shift=[TAU, 0.0], closure="fixed")
    with pytest.raises(ValueError, match="^jacobians: must be callable"):
        ihmpc.Model(2, 1, step, cost, jacobians=3)


# The Rust pipeline's numbers on the same pendulum (the crate doc-test's ring and options, its
# sizes given at run time): average cost and four states of the cycle.
RUST_AVERAGE_COST = 8.85936839458034177e-3
RUST_STATES = np.array(
    [
        [-3.41840687545932054e-2, 6.73174583119574699e0],
        [1.54650434097838230e0, 6.32164228199321343e0],
        [3.11190623521848231e0, 5.84715471691980326e0],
        [4.54740219966589976e0, 6.23241607528196973e0],
    ]
)
