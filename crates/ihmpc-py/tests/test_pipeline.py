"""The paper's hopper through Python: the offline stage, the planner contract, the closed loop
against the command-line program, and hopping."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import ihmpc
from conftest import CLI_TASK, SETTINGS

# A start off the cycle (the start of the command line's own `hopper run` test).
START = [0.0, 0.10613406792180187, 0.1, -0.2, 0.3, 0.5, 0.0, 1.0238288950762677, 0.0, 0.0]


def test_the_offline_stage_has_the_cycle_and_its_value_models(offline_stage):
    off = offline_stage
    n = off.steps
    assert n == 40
    assert off.states.shape == (n, 10) and off.controls.shape == (n, 2) and off.shift.shape == (10,)
    assert off.period == pytest.approx(n * 0.02)
    assert off.speed == pytest.approx(off.shift[0] / off.period)
    # The paper's cost as written prefers a slower gait than its 1 m/s target.
    assert 0.4 < off.speed < 0.9 and off.target_speed == 1.0 and off.speed_calibrated is None
    assert off.summary["airborne_steps"] >= 5
    assert off.summary["max_dynamics_residual"] < 1e-5
    v = off.value
    assert v["v"].shape == (n,) and v["vx"].shape == (n, 10) and v["vxx"].shape == (n, 10, 10)
    assert v["gains"].shape == (n, 2, 10) and v["least_squares"]["converged"]
    # The settings are complete and give the stage back.
    s = off.settings
    assert s["gait"]["target_speed"] == 1.0 and s["gait"]["gait_speed"] is None and s["horizon"] == 10
    assert off.model().config()["substeps"] == 3 and off.plant().config()["substeps"] == 10
    assert off.nearest(off.states[7]) == 7
    np.testing.assert_allclose(off.linear_feedback(off.states[7]), off.controls[7], atol=1e-9)
    assert off.cost(off.states[0], off.controls[0]) > 0


def test_a_saved_stage_loads_back_to_the_last_bit(offline_stage, tmp_path):
    path = tmp_path / "offline.json"
    offline_stage.save(path)
    back = ihmpc.Offline.load(path)
    np.testing.assert_array_equal(back.states, offline_stage.states)
    np.testing.assert_array_equal(back.value["vxx"], offline_stage.value["vxx"])
    assert back.settings == offline_stage.settings
    a = ihmpc.closed_loop(ihmpc.Planner(offline_stage), offline_stage.plant(), START, 30)
    b = ihmpc.closed_loop(ihmpc.Planner(back), back.plant(), START, 30)
    np.testing.assert_array_equal(a["states"], b["states"])
    saved = json.loads(path.read_text())
    saved["value"]["gains"].pop()
    path.write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="^cycle: the cycle's states and controls and the value models"):
        ihmpc.Offline.load(path)
    path.write_text("{}")
    with pytest.raises(ValueError, match="not a saved offline stage"):
        ihmpc.Offline.load(path)


def test_a_saved_stage_is_the_command_lines_offline_file(offline_stage, cli, tmp_path):
    # `Offline.save` writes the file of `ihmpc hopper offline --out FILE`: `hopper run
    # --offline FILE` takes it (checking it was made for the run's settings) and runs from it
    # what Python runs from the stage.
    path = tmp_path / "offline.json"
    offline_stage.save(path)
    assert json.loads(path.read_text())["format"] == "ihmpc-hopper-offline-1"
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"state": START}))
    out = tmp_path / "run"
    subprocess.run(
        [cli, "hopper", "run", "--init", init, "--offline", path, "--out", out, "--seconds", "0.6", "--no-figures", *CLI_TASK],
        check=True,
        capture_output=True,
    )
    traj = json.loads((out / "trajectory.json").read_text())
    run = ihmpc.closed_loop(ihmpc.Planner(ihmpc.Offline.load(path)), offline_stage.plant(), START, 30)
    np.testing.assert_array_equal(run["states"], np.array(traj["states"]))
    # A file of another version of the format is refused by name.
    saved = json.loads(path.read_text())
    saved["format"] = "ihmpc-hopper-offline-2"
    path.write_text(json.dumps(saved))
    with pytest.raises(ValueError, match='^format: version "2" of ihmpc-hopper-offline is not known'):
        ihmpc.Offline.load(path)


def test_the_planner_contract(offline_stage):
    off = offline_stage
    p = ihmpc.Planner(off)
    assert (p.horizon, p.controller, p.restart_every_step) == (10, "ihmpc", True)
    x = off.states[3]
    stats = p.plan(x)
    for key in ("cost", "initial_cost", "iterations", "accepted", "stop", "stop_meaning", "plan_seconds", "phase"):
        assert key in stats, key
    assert stats["iterations"] == 1 and stats["stop"] == "max_iterations" and stats["plan_seconds"] > 0
    u = p.action(x)
    assert u.shape == (2,) and np.all(np.abs(u) <= 200.0)
    assert p.plan_states.shape == (11, 10) and p.plan_controls.shape == (10, 2) and p.plan_gains.shape == (10, 2, 10)
    np.testing.assert_array_equal(p.plan_states[0], x)
    # On the cycle the plan is the cycle's controls.
    np.testing.assert_allclose(u, off.controls[3], atol=0.5)
    p.reset()
    mpc = ihmpc.Planner(off, horizon=5, controller="mpc", restart_every_step=False)
    assert (mpc.horizon, mpc.controller, mpc.restart_every_step) == (5, "mpc", False)
    with pytest.raises(ValueError, match='^controller: must be "ihmpc" or "mpc", got "pid"'):
        ihmpc.Planner(off, controller="pid")
    with pytest.raises(ValueError, match="^horizon: must be between 1 and"):
        ihmpc.Planner(off, horizon=0)
    with pytest.raises(ValueError, match=r"^x\[0\]: must be finite"):
        p.plan(np.full(10, np.nan))


def test_the_closed_loop_is_the_command_lines_bit_for_bit(offline_stage, cli, tmp_path):
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"state": START}))
    out = tmp_path / "run"
    subprocess.run(
        [cli, "hopper", "run", "--init", init, "--out", out, "--seconds", "2", "--no-figures", *CLI_TASK],
        check=True,
        capture_output=True,
    )
    traj = json.loads((out / "trajectory.json").read_text())
    report = json.loads((out / "outcome.json").read_text())
    off = offline_stage
    run = ihmpc.closed_loop(ihmpc.Planner(off), off.plant(), START, 100)
    assert run["states"].shape == (101, 10) and run["controls"].shape == (100, 2)
    # The same program on the same inputs: every bit the same, not merely close.
    np.testing.assert_array_equal(run["states"], np.array(traj["states"]))
    np.testing.assert_array_equal(run["controls"], np.array(traj["controls"]))
    assert traj["config"] == off.plant().config()
    timed = ("median_plan_seconds", "max_plan_seconds")
    got = {k: v for k, v in run["outcome"].items() if k not in timed}
    want = {k: v for k, v in report["outcome"].items() if k not in timed}
    assert got == want
    assert report["target_speed"] == off.target_speed and report["cycle_mean_speed"] == off.speed


def test_ihmpc_keeps_hopping_and_survives_a_push(offline_stage):
    off = offline_stage
    start = off.states[5] + np.array([0, 0, 0, 0, 0, 0.5, 0, -1.0, 0, 2.0])
    run = ihmpc.closed_loop(ihmpc.Planner(off), off.plant(), start, 250, pushes=[(100, 0.5, 0.3)])
    o = run["outcome"]
    assert o["success"], o
    assert o["reason"] == "hopping"
    assert abs(o["mean_speed"] - off.speed) < 0.2 * off.speed
    assert o["airborne_steps_window"] >= 20 and o["com_height_window"][0] > 0.45
    assert run["diverged_at"] is None and run["failed_plans"] == 0
    np.testing.assert_array_equal(run["disturbed_at"], [100])
    assert np.all(run["iterations"] == 1) and run["plan_seconds"].shape == (250,)
    assert np.all(np.abs(run["controls"]) <= 200.0)


def test_closed_loop_arguments_are_checked(offline_stage):
    off = offline_stage
    p = ihmpc.Planner(off)
    with pytest.raises(ValueError, match=r"^start: expected shape \(10,\), got \(9,\)"):
        ihmpc.closed_loop(p, off.plant(), np.zeros(9), 10)
    with pytest.raises(ValueError, match="^steps: must be between 1 and"):
        ihmpc.closed_loop(p, off.plant(), START, 0)
    with pytest.raises(ValueError, match="^start: a capsule is"):
        ihmpc.closed_loop(p, off.plant(), [0, -0.5, 0, 0, 0, 0, 0, 0, 0, 0], 10)
    with pytest.raises(ValueError, match="^plant: time_step 0.01 differs"):
        ihmpc.closed_loop(p, ihmpc.Hopper(time_step=0.01), START, 10)
    with pytest.raises(ValueError, match=r"^pushes\[0\]: the velocity change must be finite"):
        ihmpc.closed_loop(p, off.plant(), START, 10, pushes=[(3, np.nan, 0.0)])
    with pytest.raises(TypeError, match=r"^pushes\[1\]: expected \(step, dvx, dvz\)"):
        ihmpc.closed_loop(p, off.plant(), START, 10, pushes=[(3, 1.0, 0.0), "push"])
    assert SETTINGS["gait"]["target_speed"] == 1.0
