#!/usr/bin/env python3
"""MuJoCo reference timing for the hopper: mj_step and mjd_transitionFD in ground contact, for
one 20 ms step and for the same 20 ms as ten 2 ms steps (the physics step of MuJoCo's example
models and of gymnasium's hopper), the Jacobians of the ten steps chained.

Loads hopper.xml (the same three-capsule chain as ``ihmpc hopper``), sets the state that
``ihmpc hopper bench`` uses (mid-stance, foot sphere 2 mm into the ground), checks that MuJoCo
sees ground contact there, then times

* ``mj_step``: state reset + one step, minus the cost of the state reset alone (Python
  overhead), median over blocks;
* ``mjd_transitionFD``: forward differences (``flg_centered=0``, eps 1e-6) giving A (10x10)
  and B (10x2), median over blocks.

Prints one JSON object. Usage: python bench_hopper.py [--repeats N] [--block N] [--warmup N]
"""

import argparse
import json
import os
import statistics
import time

import mujoco
import numpy as np

STATE = [0.0, 0.068, 0.25, -0.5, 0.45, 0.6, -0.4, -0.8, 1.2, -0.5]
CONTROL = [10.0, -5.0]
# Second state: lying on the ground. ihmpc's smoothed contact rests 1.4 cm up (its ``lying``
# state); MuJoCo's contacts act only on penetration, so here every capsule's far end sphere
# and the foot's near one sit 1 mm into the ground (4 contacts).
LYING_MJ = [0.0, 0.069, 1.5707963267948966, 0.02, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0]


def median_per_call(fn, repeats, block, warmup):
    for _ in range(warmup):
        fn()
    per = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(block):
            fn()
        per.append((time.perf_counter() - t0) / block)
    return statistics.median(per)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--block", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=2000)
    a = ap.parse_args()

    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "hopper.xml")
    m = mujoco.MjModel.from_xml_path(path)
    d = mujoco.MjData(m)
    res = time_state(m, d, STATE, CONTROL, a)
    lying = time_state(m, d, LYING_MJ, [0.0, 0.0], a)
    fine = time_substeps(m, d, STATE, CONTROL, a, 10)
    out = {"benchmark": "mujoco-hopper", "mujoco_version": mujoco.__version__}
    out.update(res)
    out["lying"] = lying
    out["ten_2ms_steps"] = fine
    out.update({"timestep": m.opt.timestep, "repeats": a.repeats, "block": a.block, "threads": 1})
    print(json.dumps(out, indent=2))


def resetter(d, state, control):
    """A function that puts `state` (qpos, qvel) and `control` back into `d`."""
    q0 = np.array(state[:5])
    v0 = np.array(state[5:])
    u0 = np.array(control)

    def reset():
        d.qpos[:] = q0
        d.qvel[:] = v0
        d.ctrl[:] = u0

    return reset


def time_state(m, d, state, control, a):
    reset = resetter(d, state, control)

    reset()
    mujoco.mj_forward(m, d)
    ncon = int(d.ncon)
    if ncon == 0:
        raise SystemExit("benchmark state is not in contact in MuJoCo")

    def step():
        reset()
        mujoco.mj_step(m, d)

    nx = 2 * m.nv + m.na
    A = np.zeros((nx, nx))
    B = np.zeros((nx, m.nu))

    def derivs():
        reset()
        mujoco.mjd_transitionFD(m, d, 1e-6, 0, A, B, None, None)

    t_reset = median_per_call(reset, a.repeats, a.block, a.warmup)
    t_step_raw = median_per_call(step, a.repeats, a.block, a.warmup)
    t_fd_raw = median_per_call(derivs, a.repeats, a.block, a.warmup // 10)
    return {
        "mj_step_seconds": t_step_raw - t_reset,
        "mj_step_seconds_including_python_reset": t_step_raw,
        "mjd_transitionFD_seconds": t_fd_raw - t_reset,
        "mjd_transitionFD_seconds_including_python_reset": t_fd_raw,
        "python_reset_seconds": t_reset,
        "contacts": ncon,
        "state": list(state),
        "control": list(control),
    }


def time_substeps(m, d, state, control, a, n):
    """The same control step as `n` steps of timestep / n: `n` calls of mj_step, and the
    Jacobians of the control step as the product of `n` forward-difference transitions."""
    dt = m.opt.timestep
    m.opt.timestep = dt / n
    reset = resetter(d, state, control)

    def steps():
        reset()
        for _ in range(n):
            mujoco.mj_step(m, d)

    nx = 2 * m.nv + m.na
    A = np.zeros((nx, nx))
    B = np.zeros((nx, m.nu))

    def derivs():
        reset()
        fa = np.eye(nx)
        fb = np.zeros((nx, m.nu))
        for _ in range(n):
            mujoco.mjd_transitionFD(m, d, 1e-6, 0, A, B, None, None)
            fa = A @ fa
            fb = A @ fb + B
            mujoco.mj_step(m, d)

    try:
        t_reset = median_per_call(reset, a.repeats, a.block, a.warmup)
        t_steps = median_per_call(steps, a.repeats, a.block, a.warmup)
        t_fd = median_per_call(derivs, max(a.repeats // 4, 1), max(a.block // 10, 1), a.warmup // 10)
    finally:
        m.opt.timestep = dt
    return {
        "substeps": n,
        "substep_seconds": dt / n,
        "steps_seconds": t_steps - t_reset,
        "jacobian_seconds": t_fd - t_reset,
        "jacobian_method": "mjd_transitionFD (forward differences, eps 1e-6) at each substep, "
        "chained with numpy, plus the mj_step that advances the substep",
    }


if __name__ == "__main__":
    main()
