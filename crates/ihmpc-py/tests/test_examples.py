"""The example `examples/gym_hopper.py` (IHMPC on gymnasium's Hopper-v5) runs end to end: its
offline stage from nothing but the installed packages (plain MPC, a first cycle, IHMPC, the
shooting closure of strides, the value fit), one episode of the real environment, and the
JSON it promises; bad arguments are refused by name before any work."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "gym_hopper.py"


def run(*args, timeout=900):
    return subprocess.run(
        [sys.executable, str(EXAMPLE), *args], capture_output=True, text=True, timeout=timeout
    )


def test_bad_arguments_are_refused_by_name(tmp_path):
    pytest.importorskip("gymnasium")
    out = tmp_path / "out.json"
    for args, name in (
        (["--episodes", "0"], "--episodes"),
        (["--episodes", "x"], "--episodes"),
        (["--preset", "nope"], "--preset"),
    ):
        r = run(*args, "--json", str(out), timeout=120)
        assert r.returncode == 2, (args, r.stderr)
        assert name in r.stderr, (args, r.stderr)
    assert not out.exists()


def test_one_episode_of_hopper_v5_end_to_end(tmp_path):
    pytest.importorskip("gymnasium")
    pytest.importorskip("mujoco")
    out = tmp_path / "out.json"
    r = run("--episodes", "1", "--seed", "0", "--json", str(out), "--gif", "none")
    assert r.returncode == 0, r.stderr[-2000:]
    o = json.loads(out.read_text())
    for key in (
        "returns",
        "terminated",
        "episode_steps",
        "mean_forward_speed",
        "plan_seconds_median",
        "plan_seconds_max",
        "real_time_factor",
        "offline",
        "settings",
        "versions",
    ):
        assert key in o, key
    assert len(o["returns"]) == len(o["terminated"]) == len(o["episode_steps"]) == 1
    assert 1 <= o["episode_steps"][0] <= 1000
    assert o["returns"][0] > 0 and o["mean_forward_speed"] > 0
    assert 0 < o["plan_seconds_median"] <= o["plan_seconds_max"]
    # The cycle is the stride the recipe accepts: closed by the shooting to its accepted
    # residual, and travelling.
    stride = o["settings"]["offline"]["stride"]
    assert o["offline"]["closure"]["shooting_residual"] < stride["accept_residual"]
    assert o["offline"]["cycle"]["max_dynamics_residual"] < stride["accept_residual"]
    assert o["offline"]["cycle"]["steps"] >= 20 and o["offline"]["cycle"]["speed"] > 1.0
    fast = o["offline"]["fast_cycle"]
    assert o["offline"]["fast_closure"]["shooting_residual"] < stride["fast_accept_residual"]
    assert fast["max_dynamics_residual"] < stride["fast_accept_residual"]
    assert fast["steps"] >= 20 and fast["speed"] >= o["offline"]["cycle"]["speed"]
    ep = o["episodes"][0]
    assert 0 <= ep["cold_plans"] + ep["fast_replans"] <= o["episode_steps"][0]
