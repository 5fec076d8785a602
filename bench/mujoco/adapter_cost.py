#!/usr/bin/env python3
"""Per-call cost of a MuJoCo model through `ihmpc.mujoco.model` against MuJoCo itself.

    .venv/bin/python bench/mujoco/adapter_cost.py [--frame-skip K] [--repeats R] > out.json

On gymnasium's Hopper-v5 model (its own hopper.xml, loaded from the installed package) and on
the cart-pole of the package's tests: the median seconds of one step (`frame_skip` `mj_step`
calls) by MuJoCo directly, by the adapter's step callable, and of a whole DDP iteration on a
20-step horizon through the library (`ihmpc.ddp`, one iteration, derivatives included), with
the cost `x.x + u.u` as a Python callable (central differences) and as a declarative
`ihmpc.Cost` (exact derivatives, no Python). Where MuJoCo differentiates the step (every
integrator but RK4: the cart-pole, and the hopper with the Euler integrator of the Hopper-v5
example's planner model), also the Jacobians of 16 stages in one call
(`Stepper.jacobians_all`, what DDP's linearisation calls) on 1 and 2 threads, per stage.
"""
import argparse
import json
import os
import statistics
import time

import mujoco
import numpy as np

import ihmpc
import ihmpc.mujoco

CART_POLE = """
<mujoco><option timestep="0.005"/><worldbody><body name="cart">
<joint name="slider" type="slide" axis="1 0 0" damping="0.1"/><geom type="box" size="0.1 0.05 0.05" mass="1"/>
<body name="pole"><joint name="hinge" type="hinge" axis="0 1 0" damping="0.02"/>
<geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.02" mass="0.2"/></body></body></worldbody>
<actuator><motor joint="slider" gear="1"/></actuator></mujoco>
"""


def median_seconds(f, repeats):
    for _ in range(max(1, repeats // 10)):
        f()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return statistics.median(t)


def measure(name, m, frame_skip, repeats):
    d = mujoco.MjData(m)
    x = np.concatenate([m.qpos0, np.zeros(m.nv)])
    u = np.zeros(m.nu)

    def raw():
        d.qpos[:], d.qvel[:], d.ctrl[:] = x[: m.nq], x[m.nq :], u
        for _ in range(frame_skip):
            mujoco.mj_step(m, d)

    captured = {}
    real = ihmpc.mujoco.Model

    def capture(*args, **kwargs):
        captured["step"], captured["jacobians"] = args[2], kwargs["jacobians"]
        return real(*args, **kwargs)

    ihmpc.mujoco.Model = capture
    try:
        model = ihmpc.mujoco.model(m, frame_skip=frame_skip, cost=lambda x, u: float(x @ x + u @ u))
    finally:
        ihmpc.mujoco.Model = real
    step = captured["step"]
    out = {
        "model": name,
        "nx": model.nx,
        "nu": model.nu,
        "frame_skip": frame_skip,
        "integrator": str(mujoco.mjtIntegrator(m.opt.integrator)),
        "mujoco_step_seconds": median_seconds(raw, repeats),
        "adapter_step_seconds": median_seconds(lambda: step(x, u), repeats),
        "jacobians": "mjd_transitionFD, chained" if model.has_jacobians else "the library's central differences",
    }
    if captured["jacobians"] is not None and model.has_jacobians:
        out["adapter_jacobians_seconds"] = median_seconds(lambda: captured["jacobians"](x, u), repeats)
        xs, us16 = np.tile(x, (16, 1)), np.tile(u, (16, 1))
        for threads in (1, 2):
            s = ihmpc.mujoco.Stepper(m, frame_skip, threads=threads)
            t = median_seconds(lambda: s.jacobians_all(xs, us16), max(3, repeats // 16))
            out[f"adapter_jacobians_all_seconds_per_stage_threads_{threads}"] = t / 16
    us = np.zeros((20, m.nu))
    out["ddp_iteration_seconds_horizon_20"] = median_seconds(
        lambda: ihmpc.ddp(model, x, us, max_iterations=1), max(3, repeats // 100)
    )
    # The same cost, x.x + u.u, declarative (ihmpc.Cost): evaluated with exact derivatives and
    # no call into Python.
    terms = [{"kind": "quadratic", "state": i, "weight": 2.0} for i in range(model.nx)]
    terms += [{"kind": "quadratic", "control": i, "weight": 2.0} for i in range(model.nu)]
    declarative = ihmpc.mujoco.model(m, frame_skip=frame_skip, cost=ihmpc.Cost(model.nx, model.nu, terms))
    out["ddp_iteration_seconds_horizon_20_declarative_cost"] = median_seconds(
        lambda: ihmpc.ddp(declarative, x, us, max_iterations=1), max(3, repeats // 100)
    )
    out["adapter_over_mujoco_step"] = out["adapter_step_seconds"] / out["mujoco_step_seconds"]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frame-skip", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=2000)
    a = ap.parse_args()
    import gymnasium

    hopper = os.path.join(os.path.dirname(gymnasium.__file__), "envs/mujoco/assets/hopper.xml")
    euler = mujoco.MjModel.from_xml_path(hopper)
    euler.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    rows = [
        measure("gymnasium Hopper-v5 hopper.xml", mujoco.MjModel.from_xml_path(hopper), a.frame_skip, a.repeats),
        measure("the same, Euler integrator (the example's planner model)", euler, a.frame_skip, a.repeats),
        measure("cart-pole (tests/test_mujoco.py)", mujoco.MjModel.from_xml_string(CART_POLE), a.frame_skip, a.repeats),
    ]
    print(json.dumps({"mujoco": mujoco.__version__, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
