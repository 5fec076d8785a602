"""MuJoCo models as models of the library (paper eq. 1): ``x' = f(x, u)`` is ``frame_skip``
calls of ``mujoco.mj_step`` on a ``MjData`` of the model's own, never the caller's.

The state is ``x = (qpos, qvel)`` and the control is ``ctrl``. Only models whose joints are all
hinges and slides are taken: then ``qpos`` and ``qvel`` have the same size and a state
difference is a plain difference. Free and ball joints (quaternions in ``qpos``) and actuator
activations (``na > 0``, a state outside ``qpos, qvel``) are refused with a ``ValueError`` naming
the joint or the field, until they are supported.

The Jacobians ``(f_x, f_u)`` come from ``mujoco.mjd_transitionFD`` (centred differences, or
forward ones with ``centered=False``) at each
of the ``frame_skip`` physics steps, chained: ``f_x = A_k ... A_1`` and
``f_u = sum_j A_k ... A_(j+1) B_j`` (the control is held over the frame skip). For a model
integrated by RK4, which ``mjd_transitionFD`` does not take (gymnasium's ``Hopper-v5`` is
one), they are the library's central differences of the whole step.

    import mujoco, ihmpc, ihmpc.mujoco
    m = mujoco.MjModel.from_xml_path("pendulum.xml")
    model = ihmpc.mujoco.model(m, frame_skip=4, cost=lambda x, u: ...)
    cycle = ihmpc.optimize_cycle(model, states, shift=..., closure="fixed")

Every call of ``step`` sets the whole state (``qpos``, ``qvel``, ``ctrl``, ``time`` and the
solver's warm start ``qacc_warmstart`` to zero), so a step depends on ``(x, u)`` alone.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ._ihmpc import Cost, Model

_SUPPORTED = {2: "slide", 3: "hinge"}
_NAMES = {0: "free", 1: "ball", 2: "slide", 3: "hinge"}


def model(
    mj_model,
    frame_skip: int = 1,
    *,
    cost: Callable[[np.ndarray, np.ndarray], float] | Cost,
    terminal: Callable[[np.ndarray], float] | None = None,
    cost_derivatives=None,
    eps: float = 1e-6,
    centered: bool = True,
) -> Model:
    """A :class:`ihmpc.Model` of the ``mujoco.MjModel`` ``mj_model``: one step is
    ``frame_skip`` physics steps with the control held; ``cost(x, u)`` (and optionally
    ``terminal(x)`` and ``cost_derivatives``) as for :class:`ihmpc.Model`, or a declarative
    :class:`ihmpc.Cost` (:func:`cost` writes one with MuJoCo's names). ``eps`` is the
    perturbation of ``mujoco.mjd_transitionFD``, ``centered`` its choice of centred
    differences (``False``: forward differences, half the physics steps per Jacobian, the
    usual choice of an online planner)."""
    import mujoco

    if not isinstance(mj_model, mujoco.MjModel):
        raise ValueError(f"invalid value for `mj_model`: must be a mujoco.MjModel, got {type(mj_model).__name__}")
    if isinstance(frame_skip, bool) or not isinstance(frame_skip, int) or not 1 <= frame_skip <= 1000:
        raise ValueError(f"invalid value for `frame_skip`: must be an integer between 1 and 1000, got {frame_skip!r}")
    if not (isinstance(eps, float) and np.isfinite(eps) and eps > 0):
        raise ValueError(f"invalid value for `eps`: must be a positive finite float, got {eps!r}")
    if not isinstance(centered, bool):
        raise ValueError(f"invalid value for `centered`: must be True or False, got {centered!r}")
    for j in range(mj_model.njnt):
        t = int(mj_model.jnt_type[j])
        if t not in _SUPPORTED:
            name = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"#{j}"
            raise ValueError(
                f"invalid value for `mj_model`: joint {name!r} is a {_NAMES.get(t, t)} joint; "
                "only hinge and slide joints are supported (state = (qpos, qvel))"
            )
    if mj_model.na > 0:
        raise ValueError(
            f"invalid value for `mj_model`: {mj_model.na} actuator activations (na > 0) are not supported"
        )
    if mj_model.nu == 0:
        raise ValueError("invalid value for `mj_model`: the model has no actuators (nu = 0)")
    nq, nv, nu = mj_model.nq, mj_model.nv, mj_model.nu
    data = mujoco.MjData(mj_model)
    nx = nq + nv

    def load(x, u):
        data.time = 0.0
        data.qpos[:] = x[:nq]
        data.qvel[:] = x[nq:]
        data.ctrl[:] = u
        data.qacc_warmstart[:] = 0.0

    def state():
        return np.concatenate([data.qpos, data.qvel])

    def step(x, u):
        load(x, u)
        for _ in range(frame_skip):
            mujoco.mj_step(mj_model, data)
        return state()

    a = np.zeros((2 * nv, 2 * nv))
    b = np.zeros((2 * nv, nu))

    def jacobians(x, u):
        load(x, u)
        fx = np.eye(nx)
        fu = np.zeros((nx, nu))
        for _ in range(frame_skip):
            mujoco.mjd_transitionFD(mj_model, data, eps, centered, a, b, None, None)
            fx = a @ fx
            fu = a @ fu + b
            mujoco.mj_step(mj_model, data)
        return fx, fu

    # mjd_transitionFD does not take the RK4 integrator (gymnasium's MuJoCo models use it):
    # the library's central differences of the step then give the Jacobians.
    rk4 = int(mj_model.opt.integrator) == int(mujoco.mjtIntegrator.mjINT_RK4)
    return Model(
        nx, nu, step, cost, terminal, jacobians=None if rk4 else jacobians, cost_derivatives=cost_derivatives
    )


_FIELDS = ("qpos", "qvel", "ctrl")


def cost(mj_model, terms) -> Cost:
    """A declarative :class:`ihmpc.Cost` for ``model(mj_model, ...)``, its terms written with
    MuJoCo's names: each term is a dict as for :class:`ihmpc.Cost`, with ``"qpos"``,
    ``"qvel"`` (a joint's name or a ``qpos``/``qvel`` index) or ``"ctrl"`` (an actuator's name
    or index) in place of ``"state"``/``"control"``. For example gymnasium's hopper reward,
    ``forward speed + healthy bonus - 1e-3 |ctrl|^2``, is ``{"kind": "linear", "qvel":
    "rootx", "weight": -1}`` plus ``{"kind": "quadratic", "ctrl": i, "weight": 2e-3}`` per
    actuator, with its healthy range as ``{"kind": "bounds", "qpos": "rootz", "lower": 0.7,
    "weight": ...}``. Sensor values are not supported (they need MuJoCo to evaluate); an
    unknown name is a ``ValueError`` naming the term."""
    import mujoco

    nq, nv, nu = mj_model.nq, mj_model.nv, mj_model.nu
    out = []
    for k, term in enumerate(terms):
        if not isinstance(term, dict):
            raise ValueError(f"terms[{k}]: must be a dict, got {type(term).__name__}")
        keys = [f for f in _FIELDS if f in term]
        if len(keys) != 1 or "state" in term or "control" in term:
            raise ValueError(f'terms[{k}]: give exactly one of "qpos", "qvel" and "ctrl"')
        field = keys[0]
        ref = term[field]
        if isinstance(ref, str):
            if field == "ctrl":
                i = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, ref)
                if i < 0:
                    raise ValueError(f"terms[{k}].ctrl: no actuator named {ref!r}")
            else:
                j = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, ref)
                if j < 0:
                    raise ValueError(f"terms[{k}].{field}: no joint named {ref!r}")
                i = int(mj_model.jnt_qposadr[j] if field == "qpos" else mj_model.jnt_dofadr[j])
        elif isinstance(ref, (int, np.integer)) and not isinstance(ref, bool):
            i = int(ref)
            size = {"qpos": nq, "qvel": nv, "ctrl": nu}[field]
            if not 0 <= i < size:
                raise ValueError(f"terms[{k}].{field}: index {i} is out of range (size {size})")
        else:
            raise ValueError(f"terms[{k}].{field}: must be a name or an index")
        t = {key: v for key, v in term.items() if key != field}
        if field == "ctrl":
            t["control"] = i
        else:
            t["state"] = i if field == "qpos" else nq + i
        out.append(t)
    return Cost(nq + nv, nu, out)
