"""Infinite-horizon model predictive control for periodic tasks with contacts.

Python bindings of the ``ihmpc`` library (Erez, Tassa and Todorov, *Infinite-Horizon Model
Predictive Control for Periodic Tasks with Contacts*, RSS 2011):

- :class:`Hopper`: the paper's planar hopper (§VII-B, Table I) with smoothed contacts;
- :class:`Point2d`: the 2D problem of §VII-A;
- :func:`offline`: the offline stage of the hopper, its optimal limit cycle (§III-B) and the
  quadratic value models around it (§VI), as an :class:`Offline`;
- :class:`Planner`: IHMPC (§V) or plain MPC (§IV) with the planner contract ``plan(x)`` /
  ``action(x)``;
- :func:`closed_loop`: the library's closed loop of a planner driving a plant;
- :class:`Model` and :func:`ddp`: a model written in Python (sizes given at run time, the
  dynamics and costs as callables, their derivatives as callables or by central differences)
  and the library's DDP (appendix, eqs. 9-14) on it;
- the pipeline on such a model: :func:`optimize_cycle` (its limit cycle, §III-B, a
  :class:`Cycle`), :func:`fit_value` (the value models around it, §VI, a :class:`Value`),
  :class:`IhmpcPlanner` (IHMPC, §V, with the planner contract) and :func:`closed_loop_model`
  (the library's closed loop on a plant that may be another model);
- MuJoCo models (hinge and slide joints) as such models: :func:`ihmpc.mujoco.model`
  (:mod:`ihmpc.mujoco`, needs the ``mujoco`` package);
- the gymnasium environment ``ihmpc/Hopper-v0`` (:mod:`ihmpc.gym`), registered on import when
  gymnasium is installed.

Arrays go in and out as numpy float64; errors are Python exceptions carrying the library's
message, which names the offending argument.
"""

from ._ihmpc import (
    DIVERGED_SPEED,
    Cost,
    Cycle,
    Hopper,
    IhmpcPlanner,
    Model,
    Offline,
    Planner,
    Point2d,
    Value,
    __version__,
    closed_loop,
    closed_loop_model,
    ddp,
    fit_value,
    offline,
    optimize_cycle,
)

__all__ = [
    "DIVERGED_SPEED",
    "Cost",
    "Cycle",
    "Hopper",
    "IhmpcPlanner",
    "Model",
    "Offline",
    "Planner",
    "Point2d",
    "Value",
    "__version__",
    "closed_loop",
    "closed_loop_model",
    "ddp",
    "fit_value",
    "offline",
    "optimize_cycle",
]

#: The id of the hopper environment in gymnasium's registry.
HOPPER_ENV_ID = "ihmpc/Hopper-v0"


def _register_environments() -> None:
    try:
        import gymnasium
    except ImportError:  # gymnasium is optional: `pip install ihmpc[gym]`
        return
    if HOPPER_ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=HOPPER_ENV_ID,
            entry_point="ihmpc.gym:HopperEnv",
            max_episode_steps=1000,
        )


_register_environments()
