"""MuJoCo models as models of the library (paper eq. 1): ``x' = f(x, u)`` is ``frame_skip``
physics steps (``mujoco.mj_step`` with ``nstep=frame_skip``) on a ``MjData`` of the model's
own, never the caller's.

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
solver's warm start ``qacc_warmstart`` to zero), so a step depends on ``(x, u)`` alone. That is
also what lets DDP's linearisation take the stages of a trajectory in parallel
(``threads``): each thread differentiates its share of the stages on a ``MjData`` of its own
(MuJoCo releases Python's lock while it computes), and the Jacobians are the same numbers on
any thread count.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np

from ._ihmpc import Cost, Model

_SUPPORTED = {2: "slide", 3: "hinge"}
_NAMES = {0: "free", 1: "ball", 2: "slide", 3: "hinge"}


class Stepper:
    """One step of a ``mujoco.MjModel`` as the library's models take it, on a ``MjData`` of its
    own: ``step(x, u)`` is ``frame_skip`` physics steps (one ``mujoco.mj_step`` call with
    ``nstep=frame_skip``) with the control held,
    from ``x = (qpos, qvel)``; the Jacobians come from ``mujoco.mjd_transitionFD`` (``eps``,
    centred or forward differences). :func:`model` is built on it; it is public for code that
    needs the step and its Jacobians directly (a shooting method, a rollout).

    Every step sets the whole state (``qpos``, ``qvel``, ``ctrl``, ``time`` and the solver's warm
    start ``qacc_warmstart`` to zero), so a step depends on ``(x, u)`` alone. Models with free or
    ball joints, actuator activations or no actuators are refused (module docs).

    :meth:`jacobians_all` differentiates every stage of a trajectory, split over ``threads``
    threads (the caller's and ``threads - 1`` workers), each on a ``MjData`` of its own."""

    def __init__(
        self, mj_model, frame_skip: int = 1, *, eps: float = 1e-6, centered: bool = True, threads: int = 1
    ):
        import mujoco

        if not isinstance(mj_model, mujoco.MjModel):
            raise ValueError(
                f"invalid value for `mj_model`: must be a mujoco.MjModel, got {type(mj_model).__name__}"
            )
        if isinstance(frame_skip, bool) or not isinstance(frame_skip, int) or not 1 <= frame_skip <= 1000:
            raise ValueError(
                f"invalid value for `frame_skip`: must be an integer between 1 and 1000, got {frame_skip!r}"
            )
        if not (isinstance(eps, float) and np.isfinite(eps) and eps > 0):
            raise ValueError(f"invalid value for `eps`: must be a positive finite float, got {eps!r}")
        if not isinstance(centered, bool):
            raise ValueError(f"invalid value for `centered`: must be True or False, got {centered!r}")
        if isinstance(threads, bool) or not isinstance(threads, int) or not 1 <= threads <= 64:
            raise ValueError(f"invalid value for `threads`: must be an integer between 1 and 64, got {threads!r}")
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
        self._mujoco = mujoco
        self.mj_model = mj_model
        self.frame_skip = frame_skip
        self.eps = eps
        self.centered = centered
        self.threads = threads
        self.nq, self.nv, self.nu = mj_model.nq, mj_model.nv, mj_model.nu
        self.nx = self.nq + self.nv
        #: ``mjd_transitionFD`` does not take the RK4 integrator (gymnasium's MuJoCo models use it).
        self.rk4 = int(mj_model.opt.integrator) == int(mujoco.mjtIntegrator.mjINT_RK4)
        # one lane (a MjData and its scratch) per thread; the first is the caller's
        self._lanes = [_Lane(mujoco, mj_model) for _ in range(threads)]
        self.data = self._lanes[0].data
        self._pool = None  # the threads - 1 workers, started at the first parallel call

    def _load(self, lane, x, u):
        lane.data.time = 0.0
        lane.qpos[:] = x[: self.nq]
        lane.qvel[:] = x[self.nq :]
        lane.ctrl[:] = u
        lane.warm[:] = 0.0

    def _transition(self, lane):
        if self.rk4:
            raise ValueError(
                "invalid value for `mj_model`: mujoco.mjd_transitionFD does not take the RK4 integrator"
            )
        self._mujoco.mjd_transitionFD(self.mj_model, lane.data, self.eps, self.centered, lane.a, lane.b, None, None)

    def _chained(self, lane, x, u):
        self._load(lane, x, u)
        fx = np.eye(self.nx)
        fu = np.zeros((self.nx, self.nu))
        a, b = lane.a, lane.b
        for _ in range(self.frame_skip):
            self._transition(lane)
            fx = a @ fx
            fu = a @ fu + b
            self._mujoco.mj_step(self.mj_model, lane.data)
        return lane.state(), fx, fu

    def _first(self, lane, x, u):
        self._load(lane, x, u)
        self._transition(lane)
        a, b = lane.a, lane.b
        fx, fu = a.copy(), b.copy()
        for _ in range(self.frame_skip - 1):
            fu = a @ fu + b
            fx = a @ fx
        return fx, fu

    def step(self, x, u) -> np.ndarray:
        """The state after ``frame_skip`` physics steps from ``x`` with ``u`` held."""
        lane = self._lanes[0]
        self._load(lane, x, u)
        self._mujoco.mj_step(self.mj_model, lane.data, self.frame_skip)
        return lane.state()

    def step_and_jacobians(self, x, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x', f_x, f_u)``: the step and its Jacobians, ``mjd_transitionFD`` at each of the
        ``frame_skip`` physics steps chained, ``f_x = A_k ... A_1`` and ``f_u = sum_j A_k ...
        A_(j+1) B_j``."""
        return self._chained(self._lanes[0], x, u)

    def jacobians(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """``(f_x, f_u)`` of :meth:`step_and_jacobians`."""
        return self._chained(self._lanes[0], x, u)[1:]

    def jacobians_first(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """``(f_x, f_u)`` from one ``mjd_transitionFD`` ``(A, B)`` at the first physics step,
        taken as the derivative of every step of the frame skip: ``f_x = A^k`` and ``f_u =
        (A^(k-1) + ... + A + I) B``. ``frame_skip`` times cheaper than the chained Jacobians,
        exact only while ``(A, B)`` does not change over the frame skip (no contact event)."""
        return self._first(self._lanes[0], x, u)

    def jacobians_all(self, xs, us, *, first: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(f_xs, f_us)`` of shapes ``(T, nx, nx)`` and ``(T, nx, nu)``: :meth:`jacobians` (or
        :meth:`jacobians_first` with ``first=True``) at every ``(xs[i], us[i])``, the stages
        split into ``threads`` contiguous shares, one per thread and ``MjData``. Each stage
        sets the whole state, so the result is the same on any thread count."""
        xs, us = np.asarray(xs, dtype=float), np.asarray(us, dtype=float)
        t = len(xs)
        if xs.shape != (t, self.nx) or us.shape != (t, self.nu):
            raise ValueError(
                f"invalid value for `xs`, `us`: expected shapes (T, {self.nx}) and (T, {self.nu}), "
                f"got {xs.shape} and {us.shape}"
            )
        fxs, fus = np.empty((t, self.nx, self.nx)), np.empty((t, self.nx, self.nu))
        each = self._first if first else (lambda lane, x, u: self._chained(lane, x, u)[1:])

        def share(k, lo, hi):
            lane = self._lanes[k]
            for i in range(lo, hi):
                fxs[i], fus[i] = each(lane, xs[i], us[i])

        n = min(self.threads, t)
        if n <= 1:
            share(0, 0, t)
            return fxs, fus
        cuts = [t * k // n for k in range(n + 1)]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads - 1, thread_name_prefix="ihmpc-mujoco")
        futures = [self._pool.submit(share, k, cuts[k], cuts[k + 1]) for k in range(1, n)]
        share(0, cuts[0], cuts[1])
        for f in futures:
            f.result()
        return fxs, fus


class _Lane:
    """A ``MjData`` of a :class:`Stepper` and its scratch: views of its arrays (they share its
    memory, looked up once: a step is a few tens of microseconds, and each attribute lookup
    builds a new array object) and the ``mjd_transitionFD`` outputs."""

    def __init__(self, mujoco, mj_model):
        self.data = d = mujoco.MjData(mj_model)
        self.qpos, self.qvel, self.ctrl, self.warm = d.qpos, d.qvel, d.ctrl, d.qacc_warmstart
        self.a = np.zeros((2 * mj_model.nv, 2 * mj_model.nv))
        self.b = np.zeros((2 * mj_model.nv, mj_model.nu))

    def state(self):
        """``x = (qpos, qvel)`` of the data, a new array."""
        return np.concatenate((self.qpos, self.qvel))


def model(
    mj_model,
    frame_skip: int = 1,
    *,
    cost: Callable[[np.ndarray, np.ndarray], float] | Cost,
    terminal: Callable[[np.ndarray], float] | None = None,
    cost_derivatives=None,
    eps: float = 1e-6,
    centered: bool = True,
    jacobians: str = "chained",
    threads: int = 1,
) -> Model:
    """A :class:`ihmpc.Model` of the ``mujoco.MjModel`` ``mj_model``: one step is
    ``frame_skip`` physics steps with the control held (:class:`Stepper`); ``cost(x, u)`` (and
    optionally ``terminal(x)`` and ``cost_derivatives``) as for :class:`ihmpc.Model`, or a
    declarative :class:`ihmpc.Cost` (:func:`cost` writes one with MuJoCo's names). ``eps`` is
    the perturbation of ``mujoco.mjd_transitionFD``, ``centered`` its choice of centred
    differences (``False``: forward differences, half the physics steps per Jacobian, the
    usual choice of an online planner). ``jacobians``: ``"chained"`` (every physics step's,
    :meth:`Stepper.jacobians`) or ``"first"`` (the first step's held over the frame skip,
    :meth:`Stepper.jacobians_first`). DDP's linearisation takes every stage in one call
    (:meth:`Stepper.jacobians_all`), split over ``threads`` threads: the same numbers on any
    thread count, faster on as many cores. For a model integrated by RK4 the Jacobians are the
    library's central differences of the whole step."""
    if jacobians not in ("chained", "first"):
        raise ValueError(f'invalid value for `jacobians`: must be "chained" or "first", got {jacobians!r}')
    s = Stepper(mj_model, frame_skip, eps=eps, centered=centered, threads=threads)
    first = jacobians == "first"
    jac, jac_all = None, None
    if not s.rk4:
        jac = s.jacobians_first if first else s.jacobians

        def jac_all(xs, us):
            return s.jacobians_all(xs, us, first=first)

    return Model(
        s.nx, s.nu, s.step, cost, terminal, jacobians=jac, cost_derivatives=cost_derivatives, jacobians_all=jac_all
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
