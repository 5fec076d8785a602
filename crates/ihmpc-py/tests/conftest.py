"""Shared fixtures: the repository, the `ihmpc` command-line program, and one offline stage per
test session (the paper's hopper with the paper's cost as written, `--target-speed 1`: about
7 s)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

import ihmpc

ROOT = Path(__file__).resolve().parents[3]

#: The offline settings of the session's stage, the same task as `ihmpc hopper run --target-speed 1`.
SETTINGS = {"gait": {"target_speed": 1.0, "gait_speed": None}}
#: The command-line options of the same task.
CLI_TASK = ["--target-speed", "1"]


@pytest.fixture(scope="session")
def cli() -> Path:
    """The `ihmpc` program of this checkout, built with cargo if it is not there yet."""
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    if not target.is_absolute():
        target = ROOT / target
    exe = target / "release" / "ihmpc"
    if not exe.exists():
        subprocess.run(["cargo", "build", "--release", "-p", "ihmpc-cli"], cwd=ROOT, check=True)
    return exe


@pytest.fixture(scope="session")
def offline_stage() -> ihmpc.Offline:
    return ihmpc.offline(SETTINGS)
