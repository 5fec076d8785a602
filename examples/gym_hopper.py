"""IHMPC driving gymnasium's Hopper-v5 with the ``ihmpc`` package.

Infinite-Horizon Model Predictive Control (T. Erez, Y. Tassa, E. Todorov, "Infinite-Horizon
Model Predictive Control for Periodic Tasks with Contacts", RSS 2011): a short-horizon DDP
whose terminal cost is a quadratic model of the infinite-horizon value function, fitted
around a limit cycle of the task (here one hopping stride).

Recipe (all computed from the installed packages; the only asset is gymnasium's own
hopper.xml, read from ``gym.make("Hopper-v5").unwrapped.fullpath``):

  planner model  hopper.xml with the Euler integrator (0.002 s, 4 substeps = one 8 ms env
                 step), iLQR; Jacobians: the value fit and the online start planner,
                 ``mjd_transitionFD`` of each substep chained over the env step; the online
                 fast planner and offline stages 1 and 3, one ``mjd_transitionFD`` at the
                 first substep held over the env step (4x cheaper).
  offline 1      plain MPC (horizon 60, 2 iterations) from ``reset(seed=0)``, on the env
                 with its integrator switched to Euler, until it falls (504 steps);
  offline 2      ``ihmpc.optimize_cycle`` on the best-recurring stride of that run (steps
                 338..398), inverse-dynamics bounds [-1, 1], lambdas 1e4..1e10: not a true
                 cycle (residual 0.14), but its value makes a usable terminal cost for
  offline 3      IHMPC (horizon 10) on the same Euler plant, up to 1000 steps (724);
  offline 4      strides of that run closed by damped Gauss-Newton single shooting; the
                 fastest that closes to a residual below 0.03, upright and travelling, is
                 the cycle (steps 413..466, 53 steps, 2.02 m/s, residual 0.028: nearly
                 closed; 548..616 closes exactly, residual 1e-12, at 1.69 m/s); the
                 fastest that closes below 0.1 is the fast planner's cycle (421..477, 56
                 steps, 2.21 m/s, residual 0.081); ``fit_value`` fits the value models of
                 both for the online cost.
  online         per episode, from ``env.reset(seed=S+i)``, up to 1000 steps of the real
                 (RK4) env, every action from ``planner.plan(x)`` then ``planner.action(x)``.
                 Preset "adaptive": IHMPC h30 (terminal Hessians x10, 2 DDP iterations
                 per plan) on the cycle's value at the start and whenever far from the
                 fast cycle; IHMPC h16 (x100, 1 iteration per plan, as the paper's) on the
                 fast cycle's value when within 0.2 of that cycle after step 250, back to
                 h30 above 1.0; two plans per step on h30, one restarted plan on h16.

Choosing a stride. A stride is a pair of steps (i, j), 20 <= j - i < 90,
whose states best repeat (rootx ignored, velocities weighted 0.1); it is not cut at
touchdowns: in these runs both ends fall late in the push-off or just after lift-off. Stage
2 takes the best pair. Stage 4 walks the ranking, skips pairs within 3 steps of one already
tried, closes the first 10 and takes the fastest that closes to a residual below 0.03 with
|pitch| < 0.12 and travels at half the run's mean speed or more (a stride that closes by
hopping in place is refused): here 548..616 closes exactly (1.69 m/s) and 413..466 to 0.028
(2.02 m/s); 405..453 closes to 0.0034 but pitches to 0.128 rad, 405..457 stops at 0.032
(2.08 m/s), 421..477 at 0.081 (2.21 m/s), the others at 0.066-0.17. The return pays for
speed, and the value models of the nearly closed stride serve as well as those of an exact
one (docs/python.md has both). If none of the 10 qualifies, the smallest residual among the
travelling strides (else among all) is used, with a warning; a stage-3 run too short for any
stride is an error. The fast planner's cycle is the fastest of the 10, upright and
travelling, that closes below 0.1 (if none is faster than the cycle, the cycle itself): a
faster stride is harder to close, and near the cycle the short-horizon planner holds the
hopper on the inexact 2.21 m/s stride, which the start planner does not (docs/python.md).

Two plans. The start planner (horizon 30) plans twice at every step: warm-started from its
previous plan, and restarted from its cold starts (a second planner with
``restart_every_step=True``); the action is the one of the plan with the lower cost. A warm
start can hold a plan in a poor local optimum after a landing goes wrong, and the restarted
plan gets out of it. The fast planner plans once per step, restarted from its cold starts
(``restart_every_step=True``): planning both there, the restarted plan had the lower cost at
about 80% of the steps.

Guard (the fast planner and the offline closed loops). When a plan reports
``stop == "no_descent"`` or a regularisation mu > 1e4 (a plan that found no descent), the
planner is ``reset()`` and plans again, from the cold starts; the re-plan's time counts in
the step's plan time.

Command:

    python examples/gym_hopper.py --episodes 10 --seed 0 --json out/gym_hopper.json \\
        --offline out/gym_hopper-offline.npz

Measured and written to the JSON: every episode's return, termination and length; the mean
forward speed (x displacement / simulated time); the wall-clock time of each control step
(``plan`` + ``action``: both plans on the start planner, and the second ``plan`` when the
guard re-plans) as median and maximum; the real-time factor of the
online stage (simulated seconds / wall seconds, planning, env stepping and bookkeeping,
without the GIF); the offline stage's timings and cycles; every setting and the package
versions. A GIF of episode 0 is rendered afterwards from the recorded states, outside every
timed interval.

Measured (one 2-core machine, mujoco 4.1.0, gymnasium 1.4.0; the command above): the offline
stage takes 24-41 s (plain MPC 12-20 s, optimize_cycle 7-12 s, the IHMPC run 3-5 s, the
shooting 2-4 s, depending on the load) and gives the same arrays on every run: plain MPC
falls after 504 steps; the first cycle (steps 338..398) keeps a residual of 0.14 at 2.34 m/s;
the IHMPC run lasts 724 steps; the cycle is 413..466, 53 steps, shift 0.855 m, 2.018 m/s,
shooting residual 0.028; the fast planner's is 421..477, 56 steps, 0.990 m, 2.209 m/s,
residual 0.081. With the "adaptive" preset on seeds 0-9: 10/10 episodes of 1000 steps,
returns 3007-3062, mean return 3048.4, mean forward speed 2.05 m/s; plan time median 3.2 ms
(3.7 and 4.0 ms in other runs: the host's load swings), max 70.3 ms; real-time factor 0.74
(offline stage 23 s; the returns differ in the last digits of the physics between machines,
and the hopping amplifies them: on another 2-core machine, with the build before, returns
2991-3074, mean 3055.3, plan median 3.6 ms). On seeds 10-19 (``--seed 10``): 10/10, mean
return 3044.4 (3058.0 there), plan median 3.3 ms; on seeds 20-39 18/20 (seeds 26 and 28
fall after 335 and 378 steps, soon after the switch to the fast planner; 19/20 there, seed 23
falling). The Jacobians of a plan's stages are taken in one call on two threads
(``THREADS``; the same numbers on any count): the start planner's gain, the fast planner's
little. On the other machine, planning twice on the fast planner too (warm-started and
restarted): 10/10 and 10/10, mean 3048.4 and 3057.3, 18/20 on seeds 20-39, plan median 6.0
ms. With the previous rule (the fast planner at horizon 10, one plan per step, on the 2.02
m/s cycle's value, switching within 0.3 of that cycle) the same cycle gave 10/10 and 10/10 on
seeds 0-9 and 10-19, mean 2928.9 and 2939.5, and 39/40 on seeds 0-39, plan median 1.5 ms:
that cycle's speed caps a full episode at about 2950 (a full episode scores about 1000 plus
1000 times its mean speed). TD3's 3,564 after a million training steps is not reached, nor a
plan median of 2 ms (docs/python.md).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: offscreen GIF frames

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import ihmpc  # noqa: E402
import ihmpc.mujoco  # noqa: E402

ENV_ID = "Hopper-v5"
STEPS = 1000                   # env steps per episode (Hopper-v5's time limit)
DT = 0.008                     # the env step (s)
SUBSTEPS = 4                   # Euler substeps of 2 ms per 8 ms env step (the env's frame_skip)
BOUNDS = ([-1.0] * 3, [1.0] * 3)
OFFLINE_SEED = 0               # the reset the offline stage starts from (not --seed)
CACHE_VERSION = 4              # bump when the offline recipe changes
THREADS = min(2, os.cpu_count() or 1)   # DDP's Jacobians in parallel (the same numbers on any count)


def cost_terms(v, wy):
    """Declarative running cost (MuJoCo names, see ihmpc.mujoco.cost): run at speed v, torso
    at 1.3 m and upright, joints near 0, small controls; hard walls (weight 1000) at the
    env's healthy limits, a little inside them (z >= 0.95, |angle| <= 0.15)."""
    t = [
        {"kind": "quadratic", "qvel": "rootx", "weight": 2.0, "target": v},
        {"kind": "quadratic", "qpos": "rootz", "weight": 10.0, "target": 1.3},
        {"kind": "bounds", "qpos": "rootz", "lower": 0.95, "upper": 10.0, "weight": 1000.0},
        {"kind": "quadratic", "qpos": "rooty", "weight": wy, "target": 0.0},
        {"kind": "bounds", "qpos": "rooty", "lower": -0.15, "upper": 0.15, "weight": 1000.0},
        {"kind": "quadratic", "qvel": "rooty", "weight": 0.5},
        {"kind": "quadratic", "qvel": "rootz", "weight": 0.5},
    ]
    for i in range(3):
        t.append({"kind": "quadratic", "ctrl": i, "weight": 0.02})
        t.append({"kind": "quadratic", "qpos": 3 + i, "weight": 0.5, "target": 0.0})
    return t


OFFLINE_TERMS = cost_terms(v=1.5, wy=20.0)   # finding the cycle (stages 1-4)
ONLINE_TERMS = cost_terms(v=2.1, wy=50.0)    # the value fit and the online planners

PRESETS = {
    # planners as (horizon, DDP iterations per plan, terminal_hessian_scale)
    "robust": dict(robust=(30, 2, 10.0), fast=None, switch=None),
    "fast": dict(robust=(30, 2, 10.0), fast=(16, 1, 100.0), switch="fixed"),
    "adaptive": dict(robust=(30, 2, 10.0), fast=(16, 1, 100.0), switch="adaptive"),
}
# deviations are measured from the fast planner's cycle
SWITCH = dict(min_step=250, to_fast_below=0.2, to_robust_above=1.0,
              deviation_weights=[0, 1, 1, 1, 1, 1, .1, .1, .1, .1, .1, .1])
REPLAN_GUARD = dict(mu_above=1e4, stop="no_descent")

OFFLINE = dict(
    seed=OFFLINE_SEED,
    mpc=dict(horizon=60, max_iterations=2, steps=STEPS),
    cycle=dict(lambdas=[1e4, 1e6, 1e8, 1e10], max_iterations=100, max_seconds=150.0,
               closure="rootx shift optimised", bounds=BOUNDS),
    ihmpc=dict(horizon=10, max_iterations=2, terminal_hessian_scale=1.0, steps=STEPS),
    stride=dict(first_step=20, min_len=20, max_len=90, same_within=3, tries=10,
                accept_residual=0.03, accept_max_angle=0.12, accept_min_speed_ratio=0.5,
                fast_accept_residual=0.1),
    shooting=dict(iterations=60, mu=1e-3, trials=12, tolerance=1e-10,
                  state_scales=[0.3, 0.1, 0.5, 0.5, 0.5, 1, 1, 1, 1, 1, 1]),
)


def log(msg):
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- planner model

def euler_mjmodel():
    m = mujoco.MjModel.from_xml_path(gym.make(ENV_ID).unwrapped.fullpath)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    m.opt.timestep = DT / SUBSTEPS
    return m


class EulerHopper(ihmpc.mujoco.Stepper):
    """x = (qpos, qvel) -> next x after one env step (SUBSTEPS Euler mj_steps) and its
    Jacobians (forward differences), for the shooting closure; the planner's and the value
    fit's models are ``ihmpc.mujoco.model`` on the same file (``make_model``)."""

    def __init__(self):
        super().__init__(euler_mjmodel(), SUBSTEPS, centered=False)

    def rollout(self, x0, controls):
        xs = [x0]
        for u in controls:
            xs.append(self.step(xs[-1], u))
        return np.array(xs)


def make_model(terms, jac):
    """The planner's model: ``jac="first"`` takes one mjd_transitionFD at the first substep
    held over the env step (4x cheaper; the offline closed loops and the online fast planner);
    ``"full"`` chains all four (the value fit and the online start planner: 16 of 20 full
    episodes on seeds 0-19 against 13 of 20 with "first" in both online planners, measured on
    the 1.69 m/s cycle with one plan per step)."""
    m = euler_mjmodel()
    return ihmpc.mujoco.model(m, SUBSTEPS, cost=ihmpc.mujoco.cost(m, terms), centered=False,
                              jacobians="first" if jac == "first" else "chained",
                              threads=THREADS)


def as_cycle(model, states, controls, shift):
    """A Cycle of given (states, controls, shift): one Levenberg-Marquardt iteration at
    lambda 1e10, which keeps the states and fills in costs, residuals and controls."""
    return ihmpc.optimize_cycle(model, states, shift=shift, closure="fixed", controls=controls,
                                bounds=BOUNDS, lambdas=[1e10], max_iterations=1)


def travel_speed(xs):
    """Mean forward speed (m/s) of consecutive env-step states ``xs``: rootx travelled over
    the time of ``len(xs) - 1`` steps."""
    return float((xs[-1][0] - xs[0][0]) / ((len(xs) - 1) * DT))


def cycle_summary(states, shift, cyc):
    n = len(states)
    return dict(steps=n, shift=float(shift[0]), speed=float(shift[0] / (n * DT)),
                max_dynamics_residual=float(cyc.max_dynamics_residual),
                average_cost=float(cyc.average_cost))


# -------------------------------------------------------------------------------- control

def planner(model, value, horizon, iterations, hscale, terminal="value", restart=False):
    return ihmpc.IhmpcPlanner(model, value, horizon=horizon, max_iterations=iterations,
                              bounds=BOUNDS, terminal=terminal, terminal_hessian_scale=hscale,
                              second_order=False, restart_every_step=restart)


def control(pl, x, cold=None):
    """plan(x) then action(x). With ``cold`` (the same planner restarted at every step): both
    plan, and the action is the one of the plan with the lower cost ("Two plans" in the
    docstring). Else the guard: a plan that found no descent (or ended with a large
    regularisation mu) is replaced by one from the planner's cold starts after reset().
    Returns (action, whether the guard re-planned or the cold plan was taken)."""
    if cold is not None:
        warm, fresh = pl.plan(x), cold.plan(x)
        return (cold.action(x), True) if fresh["cost"] < warm["cost"] else (pl.action(x), False)
    st = pl.plan(x)
    fired = st["mu"] > REPLAN_GUARD["mu_above"] or st["stop"] == REPLAN_GUARD["stop"]
    if fired:
        pl.reset()
        pl.plan(x)
    return pl.action(x), fired


def state_of(env):
    d = env.unwrapped.data
    return np.concatenate([d.qpos, d.qvel]).copy()


def euler_closed_loop(pl, seed, steps):
    """Closed loop on gymnasium's env with its integrator switched to Euler (the planner's
    own dynamics); actions clipped to [-1, 1]. Stops when the env terminates."""
    env = gym.make(ENV_ID)
    env.unwrapped.model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    env.reset(seed=seed)
    xs, us = [state_of(env)], []
    for _ in range(steps):
        u = np.clip(control(pl, xs[-1])[0], -1.0, 1.0)
        _, _, term, trunc, _ = env.step(u)
        xs.append(state_of(env))
        us.append(u)
        if term or trunc:
            break
    return np.array(xs), np.array(us)


# --------------------------------------------------------------------------- offline stage

def ranked_strides(xs, n_controls):
    """Candidate strides (i, j), best first: how well state j repeats state i (rootx ignored,
    velocities weighted 0.1), for 20 <= i, i + 20 <= j < i + 90, j < number of controls."""
    s = OFFLINE["stride"]
    w = np.array([0, 1, 1, 1, 1, 1, .1, .1, .1, .1, .1, .1])
    out = []
    for i in range(s["first_step"], n_controls):
        j = np.arange(i + s["min_len"], min(n_controls, i + s["max_len"]))
        if len(j):
            err = np.linalg.norm((xs[j] - xs[i]) * w, axis=1)
            out += [(float(e), i, int(jj)) for e, jj in zip(err, j)]
    out.sort()
    return out


def close_stride(h, x_start, controls):
    """Exact closure of one stride by damped Gauss-Newton single shooting.

    Solves  r(x0, U) = (rollout of U from x0)[N] - (x0 + shift) = 0  for the 11 coordinates
    other than rootx (rootx's shift is free: it is whatever the stride travels). Unknowns:
    x0 without rootx (11) and the N controls (3N). The state unknowns are scaled,
    x0[1:] += sx * y with sx = 0.3 (torso height), 0.1 (pitch), 0.5 (the three joint angles),
    1 (velocities), so that the min-norm step moves the controls and velocities rather than
    the posture: the cycle stays close to what the closed loop really did (upright).
    Each iteration takes the min-norm step dz = -J^T (J J^T + mu I)^-1 r and keeps it if |r|
    decreases (then mu /= 3), else mu *= 4 and retries (up to 12 times, then it stops
    as stalled); the controls are
    clipped to [-1, 1] and saturated ones are held."""
    s = OFFLINE["shooting"]
    sx = np.array(s["state_scales"])
    x0 = x_start.copy()
    x0[0] = 0.0
    U = np.clip(controls.copy(), -1.0, 1.0)
    n = len(U)

    def residual(x0, U):
        return (h.rollout(x0, U)[-1] - x0)[1:]

    r, mu = residual(x0, U), s["mu"]
    for _ in range(s["iterations"]):
        if np.abs(r).max() < s["tolerance"]:
            break
        fx, fu, x = [], [], x0
        for u in U:
            x, a, b = h.step_and_jacobians(x, u)
            fx.append(a)
            fu.append(b)
        P, JU = np.eye(12), np.zeros((12, n, 3))   # d x_N / d u_k = fx[N-1]..fx[k+1] fu[k]
        for k in range(n - 1, -1, -1):
            JU[:, k, :] = P @ fu[k]
            P = P @ fx[k]                          # ends as d x_N / d x_0
        free = (np.abs(U) < 1 - 1e-9).reshape(-1)
        J = np.hstack([(P - np.eye(12))[1:, 1:] * sx, JU[1:].reshape(11, 3 * n) * free])
        for _ in range(s["trials"]):
            dz = -J.T @ np.linalg.solve(J @ J.T + mu * np.eye(11), r)
            x1 = x0.copy()
            x1[1:] += dz[:11] * sx
            U1 = np.clip(U + dz[11:].reshape(n, 3), -1.0, 1.0)
            r1 = residual(x1, U1)
            if np.linalg.norm(r1) < np.linalg.norm(r):
                x0, U, r, mu = x1, U1, r1, max(mu / 3, 1e-9)
                break
            mu *= 4
        else:
            break   # stalled: more trials would only shrink the step (and overflow mu)
    return h.rollout(x0, U), U, float(np.abs(r).max())


def offline_stage():
    """Stages 1-4 (see the module docstring). Returns a dict of arrays and a summary."""
    secs, out, info = {}, {}, {}
    plan_model = make_model(OFFLINE_TERMS, "first")
    fit_model = make_model(OFFLINE_TERMS, "full")

    # 1. plain MPC (terminal "none"; the planner still takes a Value: a dummy 3-point one).
    t = time.perf_counter()
    env = gym.make(ENV_ID)
    env.reset(seed=OFFLINE_SEED)
    x0 = state_of(env)
    ring = ihmpc.optimize_cycle(plan_model, np.array([x0] * 3), closure="exact",
                                max_iterations=1, lambdas=[1.0], bounds=BOUNDS)
    dummy = ihmpc.fit_value(plan_model, ring, invariant=[0], least_squares=False, rounds=1)
    c = OFFLINE["mpc"]
    pl = planner(plan_model, dummy, c["horizon"], c["max_iterations"], 1.0, terminal="none")
    xs, us = euler_closed_loop(pl, OFFLINE_SEED, c["steps"])
    out["mpc_xs"], out["mpc_us"] = xs, us
    secs["mpc"] = time.perf_counter() - t
    log(f"[offline 1/4] plain MPC h{c['horizon']}: {len(us)} steps, "
        f"{travel_speed(xs):.3f} m/s, {secs['mpc']:.1f} s")

    # 2. optimize_cycle on the best-recurring stride of that run (338..398 here).
    t = time.perf_counter()
    _, i, j = ranked_strides(xs, len(us))[0]
    shift = np.zeros(12)
    shift[0] = xs[j, 0] - xs[i, 0]
    states = xs[i:j].copy()
    states[:, 0] -= states[0, 0]
    c = OFFLINE["cycle"]
    cyc = ihmpc.optimize_cycle(fit_model, states, shift=shift, closure=[0], controls=us[i:j],
                               bounds=BOUNDS, lambdas=c["lambdas"],
                               max_iterations=c["max_iterations"], max_seconds=c["max_seconds"])
    out["c1_states"], out["c1_controls"], out["c1_shift"] = cyc.states, cyc.controls, cyc.shift
    secs["first_cycle"] = time.perf_counter() - t
    info["first_cycle"] = dict(stride=[i, j], **cycle_summary(cyc.states, cyc.shift, cyc))
    log(f"[offline 2/4] optimize_cycle on steps {i}..{j}: residual "
        f"{cyc.max_dynamics_residual:.2e}, {info['first_cycle']['speed']:.3f} m/s, "
        f"{secs['first_cycle']:.1f} s")

    # 3. IHMPC h10 with that cycle's value, on the Euler plant.
    t = time.perf_counter()
    value = ihmpc.fit_value(fit_model, as_cycle(fit_model, cyc.states, cyc.controls, cyc.shift),
                            invariant=[0])
    c = OFFLINE["ihmpc"]
    pl = planner(plan_model, value, c["horizon"], c["max_iterations"], c["terminal_hessian_scale"])
    xs, us = euler_closed_loop(pl, OFFLINE_SEED, c["steps"])
    out["ih_xs"], out["ih_us"] = xs, us
    secs["ihmpc_run"] = time.perf_counter() - t
    log(f"[offline 3/4] IHMPC h{c['horizon']} on the Euler plant: {len(us)} steps, "
        f"{travel_speed(xs):.3f} m/s, {secs['ihmpc_run']:.1f} s")

    # 4. shooting closure of strides of that run ("Choosing a stride" in the docstring):
    # candidates by recurrence, near-duplicates skipped; of those that close (to the
    # accepted residual) upright and travelling, the fastest wins; the fastest closed to the
    # fast planner's accepted residual is the fast planner's cycle.
    t = time.perf_counter()
    s, h, tried, best, fallback, fast = OFFLINE["stride"], EulerHopper(), [], None, None, None
    run_speed = travel_speed(xs)
    for _, i, j in ranked_strides(xs, len(us)):
        if len(tried) >= s["tries"]:
            break
        if any(abs(i - a) <= s["same_within"] and abs(j - b) <= s["same_within"]
               for a, b, _ in tried):
            continue
        ring, U, res = close_stride(h, xs[i], us[i:j])
        tried.append((i, j, res))
        speed = travel_speed(ring)
        travels = speed >= s["accept_min_speed_ratio"] * run_speed
        here = (i, j, ring, res, U, travels, speed)
        upright_travelling = np.abs(ring[:, 2]).max() < s["accept_max_angle"] and travels
        if upright_travelling and res < s["accept_residual"] and (best is None or speed > best[6]):
            best = here
        if (upright_travelling and res < s["fast_accept_residual"]
                and (fast is None or speed > fast[6])):
            fast = here
        # fallback: the smallest residual among the travelling strides, else among all
        if fallback is None or (not travels, res) < (not fallback[5], fallback[3]):
            fallback = here
    if fallback is None:
        raise RuntimeError(f"offline stage 4: the IHMPC run of stage 3 lasted {len(us)} steps, "
                           f"too short for a stride of {s['min_len']} steps or more")
    cycle = best or fallback
    i, j, ring, res, U, travels, speed = cycle
    if best is None:
        log(f"WARNING: no stride closed upright and travelling; using {i}..{j} "
            f"(residual {res:.1e}, {'travelling' if travels else 'in place'})")
    # the fast planner's cycle: the fastest upright, travelling stride closed below
    # fast_accept_residual, if faster than the cycle; else the cycle itself
    if fast is None or fast[6] <= speed:
        fast = cycle
    for name, c in (("cycle", cycle), ("fast", fast)):   # (i, j, ring, res, U, ...)
        shift = np.zeros(12)
        shift[0] = c[2][-1, 0] - c[2][0, 0]
        out[f"{name}_states"], out[f"{name}_controls"] = c[2][:-1], c[4]
        out[f"{name}_shift"] = shift
    secs["closure"] = time.perf_counter() - t
    info["closure"] = dict(stride=[i, j], shooting_residual=res,
                           tried=[dict(stride=[a, b], residual=r) for a, b, r in tried])
    info["fast_closure"] = dict(stride=list(fast[:2]), shooting_residual=fast[3])
    log(f"[offline 4/4] shooting closure of steps {i}..{j} (tried "
        f"{', '.join(f'{a}..{b}' for a, b, _ in tried)}): residual {res:.1e}, "
        f"{speed:.3f} m/s, {secs['closure']:.1f} s; the fast planner's: "
        f"{fast[0]}..{fast[1]}, residual {fast[3]:.1e}, {fast[6]:.3f} m/s")
    info["seconds"] = secs
    return out, info


def offline_recipe():
    return json.dumps(dict(version=CACHE_VERSION, offline=OFFLINE, terms=OFFLINE_TERMS,
                           substeps=SUBSTEPS), sort_keys=True)


def save_npz_atomic(path, **arrays):
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz")
    os.close(fd)
    np.savez(tmp, **arrays)
    os.chmod(tmp, 0o644)  # mkstemp makes 0600
    os.replace(tmp, path)


def write_json_atomic(path, obj):
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=1)
        f.write("\n")
    os.chmod(tmp, 0o644)  # mkstemp makes 0600
    os.replace(tmp, path)


# ---------------------------------------------------------------------------- online stage

class Controller:
    """One episode's planners (the start planner with its restarted twin for the second
    plan) and the preset's switching rule; deviations are measured from the fast planner's
    cycle."""

    def __init__(self, preset, model, fast_model, value, fast_value, fast_states):
        p = PRESETS[preset]
        self.switch = p["switch"]
        self.robust = planner(model, value, *p["robust"])
        self.cold = planner(model, value, *p["robust"], restart=True)   # its second plan
        # the fast planner plans once per step, restarted from its cold starts each time
        self.fast = (planner(fast_model, fast_value, *p["fast"], restart=True)
                     if p["fast"] else None)
        self.dev_value, self.dev_states = fast_value, fast_states   # deviations from the fast cycle
        self.W = np.array(SWITCH["deviation_weights"])
        self.mode, self.fast_steps = "robust", 0

    def deviation(self, x):
        dx = x - self.dev_states[self.dev_value.nearest(x)]
        dx[0] = 0.0
        return float(np.linalg.norm(dx * self.W))

    def choose(self, k, x):
        if self.switch == "fixed":
            self.mode = "fast" if k >= SWITCH["min_step"] else "robust"
        elif self.switch == "adaptive":
            dev = self.deviation(x)
            if self.mode == "robust" and dev < SWITCH["to_fast_below"] and k >= SWITCH["min_step"]:
                self.mode = "fast"
                self.fast.reset()
            elif self.mode == "fast" and dev > SWITCH["to_robust_above"]:
                self.mode = "robust"
                self.robust.reset()
        self.fast_steps += self.mode == "fast"
        if self.mode == "fast":
            return self.fast, None
        return self.robust, self.cold


def run_episode(env, seed, preset, model, fast_model, value, fast_value, fast_states):
    env.reset(seed=seed)
    ctl = Controller(preset, model, fast_model, value, fast_value, fast_states)
    xs, us, times = [state_of(env)], [], []
    ret, term, cold, replans = 0.0, False, 0, 0
    for k in range(STEPS):
        x = xs[-1]
        pl, second = ctl.choose(k, x)
        t = time.perf_counter()
        u, flag = control(pl, x, second)
        times.append(time.perf_counter() - t)
        cold += flag and second is not None
        replans += flag and second is None
        _, r, term, trunc, _ = env.step(u)
        ret += float(r)
        xs.append(state_of(env))
        us.append(u)
        if term or trunc:
            break
    n = len(us)
    return dict(seed=seed, ret=ret, terminated=bool(term), steps=n,
                speed=travel_speed(xs),
                cold_plans=cold, fast_replans=replans, fast_fraction=ctl.fast_steps / n,
                times=times, xs=np.array(xs), us=np.array(us))


# -------------------------------------------------------------------------------- the GIF

def draw_frame(m, d, size=(480, 360), scale=140.0):
    """Fallback frame: the capsules in the x-z plane (thick lines), the ground line."""
    from PIL import Image, ImageDraw
    img = Image.new("RGB", size, (235, 240, 245))
    g = ImageDraw.Draw(img)
    cx = d.qpos[0]

    def px(x, z):
        return (size[0] / 2 + scale * (x - cx), size[1] - 40 - scale * z)

    g.line([(0, size[1] - 40), (size[0], size[1] - 40)], fill=(90, 90, 90), width=2)
    for k in range(-5, 6):  # ground ticks every 0.5 m, so motion shows
        x = np.floor(cx * 2) / 2 + 0.5 * k
        g.line([px(x, 0), px(x, -0.1)], fill=(90, 90, 90), width=1)
    for i in range(m.ngeom):
        if m.geom_type[i] != mujoco.mjtGeom.mjGEOM_CAPSULE:
            continue
        axis = d.geom_xmat[i].reshape(3, 3)[:, 2] * m.geom_size[i, 1]
        a, b = d.geom_xpos[i] - axis, d.geom_xpos[i] + axis
        w = max(2, int(2 * scale * m.geom_size[i, 0]))
        g.line([px(a[0], a[2]), px(b[0], b[2])], fill=(200, 110, 40), width=w)
        for p in (a, b):
            q = px(p[0], p[2])
            g.ellipse([q[0] - w / 2, q[1] - w / 2, q[0] + w / 2, q[1] + w / 2], fill=(200, 110, 40))
    return np.asarray(img)


def write_gif(path, xs, seed, every=2, max_steps=300):
    """Replays recorded states of an episode (set qpos/qvel, mj_forward, render) on a
    separate env: MuJoCo's offscreen renderer, or the Pillow drawing if that raises."""
    import imageio.v2 as imageio
    env = gym.make(ENV_ID, render_mode="rgb_array", width=480, height=360)
    env.reset(seed=seed)
    m, d = env.unwrapped.model, env.unwrapped.data
    frames, how = [], "mujoco"
    for x in xs[:max_steps + 1:every]:
        d.qpos[:], d.qvel[:] = x[:6], x[6:]
        mujoco.mj_forward(m, d)
        if how == "mujoco":
            try:
                frames.append(np.asarray(env.render()).copy())
                continue
            except Exception as e:  # no GL: fall back for this and every later frame
                log(f"offscreen rendering failed ({type(e).__name__}: {e}); drawing with Pillow")
                how, frames = "pillow", [draw_frame(m, d) for _ in frames]
        frames.append(draw_frame(m, d))
    try:
        env.close()
    except Exception:
        pass
    # GIF delays are whole centiseconds and viewers slow down delays below 2 cs: 20 ms per
    # frame of 2 env steps (16 ms) plays at 0.8x real time.
    imageio.mimsave(path, frames, duration=20, loop=0)
    return how, len(frames)


# ---------------------------------------------------------------------------- command line

def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=10, help="1..1000 (default 10)")
    p.add_argument("--seed", type=int, default=0, help="episode i resets with seed S+i")
    p.add_argument("--json", required=True, metavar="OUT", help="results file (written atomically)")
    p.add_argument("--gif", default=None, metavar="PATH",
                   help="GIF of episode 0 (default: OUT with .gif; 'none' to skip)")
    p.add_argument("--offline", default=None, metavar="FILE.npz",
                   help="offline-stage cache: loaded if it exists, else computed and saved")
    p.add_argument("--preset", choices=sorted(PRESETS), default="adaptive")
    a = p.parse_args(argv)

    def fail(msg):
        print(f"{p.prog}: error: {msg}", file=sys.stderr)
        sys.exit(2)

    def writable_file(arg, path):
        path = os.path.abspath(path)
        if os.path.isdir(path):
            fail(f"{arg} {path!r} is a directory")
        d = os.path.dirname(path)
        try:
            os.makedirs(d, exist_ok=True)
        except OSError as e:
            fail(f"{arg}: cannot create the directory {d!r}: {e.strerror}")
        if not os.access(d, os.W_OK):
            fail(f"{arg}: the directory {d!r} is not writable")
        return path

    if not 1 <= a.episodes <= 1000:
        fail(f"--episodes must be in 1..1000, got {a.episodes}")
    if a.seed < 0 or a.seed + a.episodes - 1 > 2**32 - 1:
        fail(f"--seed: seeds S..S+N-1 must be in 0..2**32-1, got S={a.seed}")
    a.json = writable_file("--json", a.json)
    if a.gif is None:
        a.gif = os.path.splitext(a.json)[0] + ".gif"
    if a.gif.lower() == "none":
        a.gif = None
    else:
        if not a.gif.lower().endswith(".gif"):
            fail(f"--gif must end with .gif (or be 'none'), got {a.gif!r}")
        a.gif = writable_file("--gif", a.gif)
    a.cache = None
    if a.offline is not None:
        if not a.offline.endswith(".npz"):
            fail(f"--offline must end with .npz, got {a.offline!r}")
        a.offline = writable_file("--offline", a.offline)
        if os.path.exists(a.offline):
            try:
                with np.load(a.offline) as z:
                    a.cache = {k: z[k] for k in z.files}
            except Exception as e:
                fail(f"--offline {a.offline!r} exists but is not a cache of this script "
                     f"({type(e).__name__}); delete it to recompute")
            if str(a.cache.get("recipe", "")) != offline_recipe():
                fail(f"--offline {a.offline!r} was made by another recipe; delete it to recompute")
    return a


def main(argv=None):
    a = parse_args(argv)
    t_all = time.perf_counter()

    # ---- offline stage: compute (and cache) or load.
    if a.cache is not None:
        arrays = a.cache
        info = json.loads(str(arrays["info"]))
        info["loaded_from"] = a.offline
        log(f"[offline] loaded {a.offline} (computed in {sum(info['seconds'].values()):.0f} s)")
    else:
        try:
            arrays, info = offline_stage()
        except RuntimeError as e:  # a recipe that finds no cycle: say so, write nothing
            print(f"{os.path.basename(sys.argv[0])}: error: {e}", file=sys.stderr)
            sys.exit(1)
        if a.offline:
            save_npz_atomic(a.offline, recipe=offline_recipe(), info=json.dumps(info), **arrays)
            log(f"[offline] saved {a.offline}")

    # The values of the two cycles, for the online cost (an exact cycle stays one): the
    # start planner's (the cycle) and the fast planner's.
    t = time.perf_counter()
    fit_model = make_model(ONLINE_TERMS, "full")

    def fitted(name, key):
        states, shift = arrays[f"{name}_states"], arrays[f"{name}_shift"]
        cyc = as_cycle(fit_model, states, arrays[f"{name}_controls"], shift)
        info[key] = cycle_summary(states, shift, cyc)
        return cyc, ihmpc.fit_value(fit_model, cyc, invariant=[0])

    (_, value), (fcyc, fast_value) = fitted("cycle", "cycle"), fitted("fast", "fast_cycle")
    info["seconds"] = dict(info["seconds"], value_fit=time.perf_counter() - t)
    c, f = info["cycle"], info["fast_cycle"]
    log(f"[value] cycle of {c['steps']} steps, shift {c['shift']:.3f} m, {c['speed']:.3f} m/s, "
        f"residual {c['max_dynamics_residual']:.1e}, average cost {c['average_cost']:.4f}; "
        f"the fast planner's: {f['steps']} steps, {f['speed']:.3f} m/s, residual "
        f"{f['max_dynamics_residual']:.1e}; value fits {info['seconds']['value_fit']:.1f} s")

    # ---- online stage: the real Hopper-v5 (RK4), planner model as above.
    model = fit_model   # the start planner steps the same model (chained Jacobians)
    fast_model = make_model(ONLINE_TERMS, "first")   # the fast planner: first-step Jacobians
    env = gym.make(ENV_ID)
    episodes, t_online = [], time.perf_counter()
    for e in range(a.episodes):
        r = run_episode(env, a.seed + e, a.preset, model, fast_model, value, fast_value,
                        fcyc.states)
        episodes.append(r)
        log(f"[episode {e}] seed {r['seed']}: return {r['ret']:.1f}, {r['steps']} steps"
            f"{' (terminated)' if r['terminated'] else ''}, {r['speed']:.3f} m/s, plan median "
            f"{1e3 * np.median(r['times']):.1f} ms, max {1e3 * max(r['times']):.1f} ms, "
            f"fast {r['fast_fraction']:.2f}, cold plans taken {r['cold_plans']}, "
            f"fast planner's re-plans {r['fast_replans']}")
    wall = time.perf_counter() - t_online
    dt = env.unwrapped.dt
    times = np.concatenate([r["times"] for r in episodes])
    sim = sum(r["steps"] for r in episodes) * dt

    gif = None
    if a.gif:
        t = time.perf_counter()
        how, n = write_gif(a.gif, episodes[0]["xs"], episodes[0]["seed"])
        gif = dict(path=a.gif, renderer=how, frames=n, seconds=time.perf_counter() - t)
        log(f"[gif] {a.gif}: {n} frames ({how}), {gif['seconds']:.1f} s")

    p = PRESETS[a.preset]
    result = dict(
        returns=[r["ret"] for r in episodes],
        terminated=[r["terminated"] for r in episodes],
        episode_steps=[r["steps"] for r in episodes],
        mean_return=float(np.mean([r["ret"] for r in episodes])),
        episodes_without_termination=int(sum(not r["terminated"] for r in episodes)),
        mean_forward_speed=float(np.mean([r["speed"] for r in episodes])),
        plan_seconds_median=float(np.median(times)),
        plan_seconds_max=float(np.max(times)),
        real_time_factor=float(sim / wall),
        episodes=[dict(seed=r["seed"], forward_speed=r["speed"],
                       cold_plans=r["cold_plans"], fast_replans=r["fast_replans"],
                       fast_fraction=r["fast_fraction"],
                       plan_seconds_median=float(np.median(r["times"])),
                       plan_seconds_max=float(np.max(r["times"]))) for r in episodes],
        online_seconds=wall,
        total_seconds=time.perf_counter() - t_all,
        offline=info,
        gif=gif,
        settings=dict(
            env=ENV_ID, episodes=a.episodes, seed=a.seed, steps=STEPS, preset=a.preset,
            robust_planner=dict(zip(("horizon", "max_iterations", "terminal_hessian_scale"),
                                    p["robust"]),
                                two_plans="warm-started and restarted, the lower cost's action"),
            fast_planner=(dict(zip(("horizon", "max_iterations", "terminal_hessian_scale"),
                                   p["fast"]), restart_every_step=True,
                                   value="the fast cycle's")
                          if p["fast"] else None),
            switch=p["switch"], switch_rule=SWITCH if p["switch"] else None,
            second_order=False, control_bounds=BOUNDS, replan_guard=REPLAN_GUARD,
            planner_model=dict(xml=gym.make(ENV_ID).unwrapped.fullpath, integrator="Euler",
                               timestep=DT / SUBSTEPS, substeps=SUBSTEPS,
                               jacobians=dict(
                                   robust_planner="chained mjd_transitionFD of every substep",
                                   fast_planner="one mjd_transitionFD per step: A^4, sum A^j B"),
                               offline_closed_loop_jacobians="one mjd_transitionFD per step: A^4, sum A^j B",
                               value_fit_jacobians="chained mjd_transitionFD of every substep",
                               jacobian_threads=THREADS),
            value_fit=dict(invariant=[0], least_squares=True),
            online_cost_terms=ONLINE_TERMS, offline_cost_terms=OFFLINE_TERMS, offline=OFFLINE,
            offline_cache=a.offline, json=a.json, gif=a.gif,
            mujoco_gl=os.environ.get("MUJOCO_GL")),
        versions=dict(ihmpc=getattr(ihmpc, "__version__", "unknown"), mujoco=mujoco.__version__,
                      gymnasium=gym.__version__, numpy=np.__version__, python=sys.version.split()[0]),
    )
    write_json_atomic(a.json, result)
    log(f"[done] mean return {result['mean_return']:.1f}, "
        f"{result['episodes_without_termination']}/{a.episodes} without termination, "
        f"{result['mean_forward_speed']:.3f} m/s, plan median "
        f"{1e3 * result['plan_seconds_median']:.1f} ms, max {1e3 * result['plan_seconds_max']:.1f} ms, "
        f"real-time factor {result['real_time_factor']:.2f}; {a.json}")


if __name__ == "__main__":
    main()
