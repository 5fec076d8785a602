"""MuJoCo models as models of the library (`ihmpc.mujoco.model`): the step is MuJoCo's on the
model's own data, the chained `mjd_transitionFD` Jacobians agree with central differences of
the step, unsupported joints are refused by name, and the library's DDP runs on it."""

import mujoco
import numpy as np
import pytest

import ihmpc
import ihmpc.mujoco

CART_POLE = """
<mujoco>
  <option timestep="0.005"/>
  <worldbody>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0" damping="0.1"/>
      <geom type="box" size="0.1 0.05 0.05" mass="1"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0" damping="0.02"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.02" mass="0.2"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="slider" gear="1"/></actuator>
</mujoco>
"""


def cost(x, u):
    return float(x[0] ** 2 + (x[1] - np.pi) ** 2 + 0.1 * x[3] ** 2 + 0.01 * u[0] ** 2)


@pytest.fixture(scope="module")
def mj():
    return mujoco.MjModel.from_xml_string(CART_POLE)


def test_step_is_mujocos_on_its_own_data(mj):
    model = ihmpc.mujoco.model(mj, frame_skip=4, cost=cost)
    assert (model.nx, model.nu) == (4, 1) and model.has_jacobians
    step, _ = callables(mj, 4)
    x, u = np.array([0.1, 0.3, -0.2, 1.0]), np.array([2.0])
    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:], d.ctrl[:] = x[:2], x[2:], u
    for _ in range(4):
        mujoco.mj_step(mj, d)
    first = step(x, u)
    np.testing.assert_array_equal(first, np.concatenate([d.qpos, d.qvel]))
    # The same again: the step depends on (x, u) alone, not on the data's history.
    step(first, u)
    np.testing.assert_array_equal(step(x, u), first)


def test_chained_jacobians_match_central_differences(mj):
    frame_skip = 4
    data = mujoco.MjData(mj)

    def step(x, u):
        data.time = 0.0
        data.qpos[:], data.qvel[:], data.ctrl[:] = x[:2], x[2:], u
        data.qacc_warmstart[:] = 0.0
        for _ in range(frame_skip):
            mujoco.mj_step(mj, data)
        return np.concatenate([data.qpos, data.qvel])

    _, jac = callables(mj, frame_skip)
    x, u = np.array([0.1, 0.3, -0.2, 1.0]), np.array([2.0])
    fx, fu = jac(x, u)
    h = 1e-6
    fx_fd = np.column_stack([(step(x + h * e, u) - step(x - h * e, u)) / (2 * h) for e in np.eye(4)])
    fu_fd = np.column_stack([(step(x, u + h * e) - step(x, u - h * e)) / (2 * h) for e in np.eye(1)])
    np.testing.assert_allclose(fx, fx_fd, atol=1e-6, rtol=1e-5)
    np.testing.assert_allclose(fu, fu_fd, atol=1e-7, rtol=1e-5)


def callables(mj, frame_skip):
    """The `step` and `jacobians` callables the adapter gives `ihmpc.Model`."""
    captured = {}
    real = ihmpc.mujoco.Model

    def capture(*args, **kwargs):
        captured["step"] = args[2]
        captured.update(kwargs)
        return real(*args, **kwargs)

    ihmpc.mujoco.Model = capture
    try:
        ihmpc.mujoco.model(mj, frame_skip=frame_skip, cost=cost)
    finally:
        ihmpc.mujoco.Model = real
    return captured["step"], captured["jacobians"]


def test_ddp_on_a_mujoco_model_lowers_the_cost(mj):
    model = ihmpc.mujoco.model(mj, frame_skip=4, cost=cost)
    x0 = np.zeros(4)
    out = ihmpc.ddp(model, x0, np.zeros((40, 1)), max_iterations=30)
    assert np.isfinite(out["cost"]) and out["cost"] < 0.9 * out["initial_cost"]


def test_unsupported_models_are_refused_by_name():
    free = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="b"><freejoint name="root"/><geom size="0.1"/></body></worldbody>'
        '<actuator><motor joint="root" gear="1 0 0 0 0 0"/></actuator></mujoco>'
    )
    with pytest.raises(ValueError, match="'root' is a free joint"):
        ihmpc.mujoco.model(free, cost=cost)
    mj = mujoco.MjModel.from_xml_string(CART_POLE)
    with pytest.raises(ValueError, match="frame_skip"):
        ihmpc.mujoco.model(mj, frame_skip=0, cost=cost)
    with pytest.raises(ValueError, match="mj_model"):
        ihmpc.mujoco.model("cart_pole.xml", cost=cost)


def test_rk4_models_take_central_differences_of_the_step():
    rk4 = mujoco.MjModel.from_xml_string(CART_POLE.replace('<option timestep="0.005"/>', '<option timestep="0.005" integrator="RK4"/>'))
    model = ihmpc.mujoco.model(rk4, frame_skip=4, cost=cost)
    assert not model.has_jacobians
    out = ihmpc.ddp(model, np.zeros(4), np.zeros((40, 1)), max_iterations=30)
    assert np.isfinite(out["cost"]) and out["cost"] < 0.9 * out["initial_cost"]


DECLARATIVE = [
    {"kind": "quadratic", "qpos": "slider", "weight": 2.0},
    {"kind": "quadratic", "qpos": "hinge", "weight": 2.0, "target": np.pi},
    {"kind": "quadratic", "qvel": "hinge", "weight": 0.2},
    {"kind": "quadratic", "ctrl": 0, "weight": 0.02},
]


def test_declarative_cost_is_the_callable_cost_without_python(mj):
    c = ihmpc.mujoco.cost(mj, DECLARATIVE)
    assert len(c) == 4
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, u = rng.normal(size=4), rng.normal(size=1)
        assert c(x, u) == pytest.approx(cost(x, u), rel=1e-14, abs=1e-14)
    declarative = ihmpc.mujoco.model(mj, frame_skip=4, cost=c)
    assert declarative.has_declarative_cost and declarative.has_cost_derivatives
    callable_cost = ihmpc.mujoco.model(mj, frame_skip=4, cost=cost)
    a = ihmpc.ddp(declarative, np.zeros(4), np.zeros((40, 1)), max_iterations=30)
    b = ihmpc.ddp(callable_cost, np.zeros(4), np.zeros((40, 1)), max_iterations=30)
    assert a["initial_cost"] == pytest.approx(b["initial_cost"], rel=1e-12)
    # Exact cost derivatives against central differences: the same descent, to the differences'
    # accuracy.
    assert a["cost"] == pytest.approx(b["cost"], rel=1e-3)


def test_declarative_cost_errors_name_the_term(mj):
    with pytest.raises(ValueError, match=r"terms\[0\].qpos: no joint named 'nope'"):
        ihmpc.mujoco.cost(mj, [{"kind": "quadratic", "qpos": "nope", "weight": 1.0}])
    with pytest.raises(ValueError, match=r"terms\[1\].ctrl: index 3 is out of range"):
        ihmpc.mujoco.cost(mj, [DECLARATIVE[0], {"kind": "linear", "ctrl": 3, "weight": 1.0}])
    with pytest.raises(ValueError, match=r"terms\[0\].tarrget: unknown key"):
        ihmpc.Cost(4, 1, [{"kind": "quadratic", "state": 0, "weight": 1.0, "tarrget": 1.0}])
    with pytest.raises(ValueError, match=r"terms\[0\].kind"):
        ihmpc.Cost(4, 1, [{"kind": "cubic", "state": 0, "weight": 1.0}])
    with pytest.raises(ValueError, match=r"terms\[0\]"):
        ihmpc.Cost(4, 1, [{"kind": "bounds", "state": 0, "weight": 1.0, "lower": 1.0, "upper": 0.0}])
    with pytest.raises(ValueError, match="the Cost was made for nx=3"):
        ihmpc.Model(4, 1, lambda x, u: x, ihmpc.Cost(3, 1, []))
    with pytest.raises(ValueError, match="cost_derivatives"):
        ihmpc.Model(4, 1, lambda x, u: x, ihmpc.Cost(4, 1, []), cost_derivatives=lambda x, u: None)


def test_a_short_hopper_v5_episode_under_receding_horizon_ddp_does_not_terminate():
    """gymnasium's own Hopper-v5 (its hopper.xml as installed, its reward and termination):
    every action of 60 environment steps from a seeded reset is the first control of a
    warm-started DDP plan on the library's model of the same file (Euler integration, since
    `mjd_transitionFD` does not take the environment's RK4), with a declarative cost built
    from the environment's reward terms. The episode does not terminate and moves forward."""
    gym = pytest.importorskip("gymnasium")
    env = gym.make("Hopper-v5")
    m = mujoco.MjModel.from_xml_path(env.unwrapped.fullpath)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    terms = [
        {"kind": "quadratic", "qvel": "rootx", "weight": 2.0, "target": 1.0},
        {"kind": "quadratic", "qpos": "rootz", "weight": 10.0, "target": 1.3},
        {"kind": "bounds", "qpos": "rootz", "lower": 0.95, "weight": 1000.0},
        {"kind": "quadratic", "qpos": "rooty", "weight": 50.0},
        {"kind": "bounds", "qpos": "rooty", "lower": -0.15, "upper": 0.15, "weight": 1000.0},
    ] + [
        t
        for a in range(m.nu)
        for t in (
            {"kind": "quadratic", "ctrl": a, "weight": 0.02},
            {"kind": "bounds", "ctrl": a, "lower": -1.0, "upper": 1.0, "weight": 1000.0},
        )
    ]
    model = ihmpc.mujoco.model(m, frame_skip=env.unwrapped.frame_skip, cost=ihmpc.mujoco.cost(m, terms), centered=False)
    assert model.has_jacobians and model.has_declarative_cost
    env.reset(seed=0)
    data = env.unwrapped.data
    horizon = 15
    controls = np.zeros((horizon, m.nu))
    x_start = float(data.qpos[0])
    total = 0.0
    for k in range(60):
        x = np.concatenate([data.qpos, data.qvel])
        plan = ihmpc.ddp(model, x, controls, max_iterations=2)
        assert np.all(np.isfinite(plan["states"])) and plan["cost"] <= plan["initial_cost"] + 1e-9
        controls = np.vstack([plan["controls"][1:], plan["controls"][-1:]])
        _, reward, terminated, truncated, _ = env.step(np.clip(plan["controls"][0], -1.0, 1.0))
        total += reward
        assert not terminated, f"terminated at step {k}"
        assert not truncated
    assert np.isfinite(total) and total > 60.0
    assert data.qpos[0] > x_start


def test_stepper_and_the_first_step_jacobians(mj):
    """`ihmpc.mujoco.Stepper` is the model's step; with one physics step per step the
    first-step Jacobians are the chained ones, and with four they are `A^4` and
    `(A^3 + A^2 + A + I) B` of the first step's `(A, B)`."""
    x, u = np.array([0.1, 2.5, -0.3, 0.4]), np.array([0.7])
    one = ihmpc.mujoco.Stepper(mj, 1, centered=False)
    np.testing.assert_array_equal(one.jacobians_first(x, u)[0], one.jacobians(x, u)[0])
    np.testing.assert_array_equal(one.jacobians_first(x, u)[1], one.jacobians(x, u)[1])
    four = ihmpc.mujoco.Stepper(mj, 4, centered=False)
    a, b = one.jacobians(x, u)
    fx, fu = four.jacobians_first(x, u)
    np.testing.assert_allclose(fx, np.linalg.matrix_power(a, 4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(fu, (a @ a @ a + a @ a + a + np.eye(4)) @ b, rtol=0, atol=1e-12)
    model = ihmpc.mujoco.model(mj, frame_skip=4, cost=cost, centered=False, jacobians="first")
    assert model.has_jacobians
    np.testing.assert_array_equal(four.step(x, u), four.step_and_jacobians(x, u)[0])
    with pytest.raises(ValueError, match=r"^invalid value for `jacobians`"):
        ihmpc.mujoco.model(mj, frame_skip=4, cost=cost, jacobians="last")
    with pytest.raises(ValueError, match=r"^invalid value for `centered`"):
        ihmpc.mujoco.Stepper(mj, 4, centered=1)
    rk4 = mujoco.MjModel.from_xml_string(CART_POLE.replace('timestep="0.005"', 'timestep="0.005" integrator="RK4"'))
    with pytest.raises(ValueError, match="RK4"):
        ihmpc.mujoco.Stepper(rk4, 2).jacobians(x, u)


def test_jacobians_of_all_stages_are_the_same_on_any_thread_count():
    """`Stepper.jacobians_all` splits the stages over threads, each on a MjData of its own:
    on gymnasium's hopper (Euler, 4 substeps, contacts on the way) along a rollout, the chained
    and the first-step Jacobians of every stage are those of `jacobians` and
    `jacobians_first` stage by stage, to the last bit, on 1, 2 and 3 threads; and one DDP
    iteration asks the model for them in one call."""
    gym = pytest.importorskip("gymnasium")
    hopper = mujoco.MjModel.from_xml_path(gym.make("Hopper-v5").unwrapped.fullpath)
    hopper.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    hopper.opt.timestep = 0.002
    one = ihmpc.mujoco.Stepper(hopper, 4, centered=False)
    rng = np.random.default_rng(7)
    us = rng.uniform(-1.0, 1.0, (12, 3))
    xs = [np.concatenate([hopper.qpos0, np.zeros(hopper.nv)])]
    xs[0][1] = 0.05  # rootz: starts low, so the foot touches the floor
    for u in us[:-1]:
        xs.append(one.step(xs[-1], u))
    xs = np.array(xs)
    for first in (False, True):
        each = one.jacobians_first if first else one.jacobians
        fx1, fu1 = (np.array(m) for m in zip(*(each(x, u) for x, u in zip(xs, us))))
        for threads in (1, 2, 3):
            s = ihmpc.mujoco.Stepper(hopper, 4, centered=False, threads=threads)
            fxs, fus = s.jacobians_all(xs, us, first=first)
            np.testing.assert_array_equal(fxs, fx1)
            np.testing.assert_array_equal(fus, fu1)
    with pytest.raises(ValueError, match=r"^invalid value for `threads`"):
        ihmpc.mujoco.Stepper(hopper, 4, threads=0)
    with pytest.raises(ValueError, match=r"^invalid value for `xs`, `us`"):
        one.jacobians_all(xs, us[:-1])

    calls = {"each": 0, "all": 0}
    s = ihmpc.mujoco.Stepper(hopper, 4, centered=False, threads=2)

    def each(x, u):
        calls["each"] += 1
        return s.jacobians_first(x, u)

    def every(xs, us):
        calls["all"] += 1
        return s.jacobians_all(xs, us, first=True)

    def energy(x, u):
        return float(x[6] ** 2 + u @ u)

    both = ihmpc.Model(12, 3, s.step, energy, jacobians=each, jacobians_all=every)
    alone = ihmpc.Model(12, 3, s.step, energy, jacobians=each)
    assert both.has_jacobians
    a = ihmpc.ddp(both, xs[0], us, max_iterations=1)
    assert calls == {"each": 0, "all": 1}, calls
    b = ihmpc.ddp(alone, xs[0], us, max_iterations=1)
    assert calls == {"each": len(us), "all": 1}, calls
    np.testing.assert_array_equal(a["controls"], b["controls"])
