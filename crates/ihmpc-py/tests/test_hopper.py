"""The hopper and the 2D problem through Python: shapes, error messages, derivatives, and the
same answers as the command-line program."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import ihmpc

STANDING = np.array([0.0, 0.07, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
# Mid-stance, the foot sphere 2 mm in the ground moving forward and down, legs bent (the
# benchmark state of `ihmpc bench hopper`), a state in flight, and one lying on the ground.
STANCE = np.array([0.0, 0.068, 0.25, -0.5, 0.45, 0.6, -0.4, -0.8, 1.2, -0.5])
FLIGHT = np.array([0.3, 0.4, 0.2, -0.4, 0.6, 1.0, 0.5, -1.0, 2.0, -1.5])
LYING = np.array([0.0, 0.0839, 1.5684, 0.0205, 0.0040, 0.1, 0.0, 0.2, 0.0, 0.0])


def test_dimensions_and_shapes():
    h = ihmpc.Hopper()
    assert (ihmpc.Hopper.nx, ihmpc.Hopper.nu, h.nx, h.nu) == (10, 2, 10, 2)
    assert h.time_step == 0.02
    assert h.torque_limit == 200.0
    u = np.array([10.0, -5.0])
    nxt = h.step(STANCE, u)
    assert nxt.shape == (10,) and nxt.dtype == np.float64
    n2, fx, fu = h.jacobians(STANCE, u)
    assert (n2.shape, fx.shape, fu.shape) == ((10,), (10, 10), (10, 2))
    np.testing.assert_allclose(n2, nxt, rtol=0, atol=1e-12)
    p, v = h.com(STANCE)
    assert p.shape == (2,) and v.shape == (2,)
    assert isinstance(h.energy(STANCE), float)
    # Lists and integer arrays are taken as float64 arrays.
    np.testing.assert_array_equal(h.step(STANCE.tolist(), [10, -5]), nxt)
    frame = h.render(STANCE, width=320, height=240, label="t = 0")
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.min() < 100 and frame.max() == 255


def test_wrong_shapes_nans_and_unknown_keys_name_the_argument():
    h = ihmpc.Hopper()
    with pytest.raises(ValueError, match=r"^x: expected shape \(10,\), got \(3,\)$"):
        h.step(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match=r"^u: expected shape \(2,\), got \(2, 1\)$"):
        h.step(STANDING, np.zeros((2, 1)))
    bad = STANDING.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match=r"^x\[4\]: must be finite, got NaN$"):
        h.jacobians(bad, np.zeros(2))
    with pytest.raises(ValueError, match=r"^u\[1\]: must be finite"):
        h.step(STANDING, [0.0, np.inf])
    with pytest.raises(TypeError, match="^x: expected an array of numbers"):
        h.energy("standing")
    with pytest.raises(ValueError, match="^foo: unknown setting of Hopper; the settings are .*top_length"):
        ihmpc.Hopper(foo=1)
    with pytest.raises(ValueError, match="^torque_limit: "):
        ihmpc.Hopper(torque_limit="lots")
    with pytest.raises(ValueError, match="^torque_limit: must be positive"):
        ihmpc.Hopper(torque_limit=-1.0)
    with pytest.raises(ValueError, match="^top_length: must be finite, got NaN"):
        ihmpc.Hopper(top_length=float("nan"))
    with pytest.raises(ValueError, match="^substeps: must be between 1 and 1000, got 0"):
        ihmpc.Hopper(substeps=0)
    with pytest.raises(ValueError, match="^x: a capsule is 0.5700 m inside the ground"):
        h.check_state([0, -0.5, 0, 0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="^q: unknown setting of Point2d"):
        ihmpc.Point2d(q=1.0)
    with pytest.raises(ValueError, match="^k: must be finite and non-negative"):
        ihmpc.Point2d(k=-1.0)
    with pytest.raises(ValueError, match=r"^x: expected shape \(2,\), got \(3,\)$"):
        ihmpc.Point2d().step([0, 0, 0], [0])
    with pytest.raises(ValueError, match="^settings: unknown field `bogus`"):
        ihmpc.offline({"bogus": 1})
    with pytest.raises(ValueError, match="^steps: need between 6 and 1000, got 3"):
        ihmpc.offline({"gait": {"steps": 3}})
    with pytest.raises(ValueError, match="^settings.seed: must be finite"):
        ihmpc.offline({"seed": float("nan")})
    with pytest.raises(OSError, match="no-such-settings.json"):
        ihmpc.offline("/nonexistent/no-such-settings.json")
    with pytest.raises(ValueError, match="^target_speed: must be finite"):
        h.task_cost(STANDING, [0, 0], target_speed=float("nan"))
    with pytest.raises(ValueError, match="^width: must be between 1 and 4096"):
        h.render(STANDING, width=0)


def test_settings_mirror_the_model_file_and_the_command_line():
    assert ihmpc.Hopper(torque_limit="unlimited").torque_limit is None
    assert ihmpc.Hopper(torque_limit=None).torque_limit is None
    assert ihmpc.Hopper(torque_limit=50).torque_limit == 50.0
    long = ihmpc.Hopper(top_length=0.8)
    assert long.describe()["segments"][2]["length_m"] == 0.8
    assert long.config()["top_length"] == 0.8
    assert ihmpc.Hopper(substeps=3, integrator="euler").config()["integrator"] == "euler"
    free = ihmpc.Hopper(contact=False)
    assert not free.contact
    # In flight without the ground the centre of mass falls by exactly g h per step.
    x = free.step(STANDING, [0, 0])
    assert x[6] == pytest.approx(-9.81 * 0.02, abs=1e-12)


def test_describe_is_the_command_lines_model(cli):
    for args, settings in [([], {}), (["--top-length", "0.8"], {"top_length": 0.8})]:
        out = subprocess.run([cli, "hopper", "model", "--json", *args], check=True, capture_output=True)
        assert ihmpc.Hopper(**settings).describe() == json.loads(out.stdout)


def test_step_and_step_report_are_the_command_lines(cli):
    h = ihmpc.Hopper()
    lines = [{"state": x.tolist(), "control": [10.0, -5.0]} for x in (STANCE, FLIGHT, LYING)]
    text = "".join(json.dumps(line) + "\n" for line in lines)
    out = subprocess.run([cli, "hopper", "step", "--report"], input=text.encode(), check=True, capture_output=True)
    for line, answer in zip(lines, out.stdout.decode().splitlines()):
        want = json.loads(answer)
        got = h.step_report(line["state"], line["control"])
        assert isinstance(got["next_state"], np.ndarray)
        np.testing.assert_array_equal(got["next_state"], want["next_state"])
        np.testing.assert_array_equal(h.step(line["state"], line["control"]), want["next_state"])
        got["next_state"] = got["next_state"].tolist()
        assert got == want
    assert h.step_report(STANCE, [10.0, -5.0])["in_contact"]
    assert not h.step_report(FLIGHT, [0.0, 0.0])["in_contact"]


@pytest.mark.parametrize("x", [STANCE, FLIGHT, LYING], ids=["stance", "flight", "lying"])
def test_jacobians_match_central_differences_of_the_step(x):
    h = ihmpc.Hopper()
    u = np.array([30.0, -20.0])
    _, fx, fu = h.jacobians(x, u)
    eps = 1e-6
    num_x = np.column_stack([(h.step(x + eps * e, u) - h.step(x - eps * e, u)) / (2 * eps) for e in np.eye(10)])
    num_u = np.column_stack([(h.step(x, u + eps * e) - h.step(x, u - eps * e)) / (2 * eps) for e in np.eye(2)])
    scale = 1.0 + np.abs(fx).max()
    np.testing.assert_allclose(fx, num_x, rtol=0, atol=2e-6 * scale)
    np.testing.assert_allclose(fu, num_u, rtol=0, atol=2e-6 * (1.0 + np.abs(fu).max()))
    # A torque beyond the limit is clamped: it does not respond to its command.
    _, _, fu_sat = h.jacobians(x, [500.0, 0.0])
    assert np.all(fu_sat[:, 0] == 0.0) and np.any(fu_sat[:, 1] != 0.0)


def test_task_cost_is_the_papers():
    h = ihmpc.Hopper()
    u = np.array([3.0, -4.0])
    _, v = h.com(FLIGHT)
    p, _ = h.com(FLIGHT)
    want = 10 * (v[0] - 1.0) ** 2 + 0.1 * (p[1] - 1.0) ** 2 + 0.01 * 25.0
    assert h.task_cost(FLIGHT, u) == pytest.approx(want, rel=1e-14)
    want_fast = 10 * (v[0] - 1.6) ** 2 + 0.1 * (p[1] - 1.0) ** 2 + 0.02 * 25.0
    assert h.task_cost(FLIGHT, u, target_speed=1.6, control_weight=0.02) == pytest.approx(want_fast, rel=1e-14)


def test_diverged_and_check_state():
    h = ihmpc.Hopper()
    assert not ihmpc.Hopper.diverged(STANCE)
    fast = STANCE.copy()
    fast[8] = 2 * ihmpc.DIVERGED_SPEED
    assert ihmpc.Hopper.diverged(fast)
    assert ihmpc.Hopper.diverged(np.full(10, np.nan))
    h.check_state(STANCE)
    assert h.clearance(STANDING) == pytest.approx(0.0, abs=1e-15)


def test_point2d_is_the_2d_problem():
    p = ihmpc.Point2d()
    assert (p.nx, p.nu, p.time_step) == (2, 1, 0.055)
    x, u = np.array([0.5, -0.3]), np.array([0.7])
    h, k = 0.055, 0.5
    np.testing.assert_allclose(p.step(x, u), [x[0] + h * x[1], x[1] + h * (u[0] - k * np.sin(x[0]))], rtol=1e-15)
    assert p.cost(x, u) == pytest.approx(h * ((x @ x - 1) ** 2 + 0.5 * u[0] ** 2), rel=1e-14)
    nxt, fx, fu = p.jacobians(x, u)
    np.testing.assert_allclose(fx, [[1, h], [-h * k * np.cos(x[0]), 1]], rtol=1e-15)
    np.testing.assert_allclose(fu, [[0], [h]], rtol=1e-15)
    assert ihmpc.Point2d(k=0.0, h=0.1).config()["h"] == 0.1
