"""The paper's planar hopper (§VII-B) as a gymnasium environment, ``ihmpc/Hopper-v0``.

- observation: the 10-d state of :class:`ihmpc.Hopper` (float64);
- action: the ankle and knee torques (N m), a ``Box`` within the plant's torque limit
  (200 N m by default); an action outside it is clipped;
- reward: minus the running cost of the hopping task at the state and action,
  ``10 (vx_com - v*)^2 + 0.1 (z_com - 1)^2 + 0.01 |u|^2`` (the paper's weights; ``v*`` is
  1 m/s, or the calibrated target speed of the offline stage given as ``offline``);
- ``reset(seed=...)`` draws the start with the environment's seeded numpy generator: the
  standing pose, or a cycle state at a random phase when ``offline`` is given, its angles
  moved by ``U(-noise, noise)`` rad and its velocities by ``N(0, noise^2)``, lifted out of the
  ground if needed (``options={"state": x}`` starts at ``x``; ``options={"start": "standing"}``
  or ``"cycle"`` chooses the family);
- termination when the plant refuses the next state (a capsule more than 2 cm in the ground)
  or the simulation diverges (a coordinate not finite or a velocity beyond 1000); the
  observation is then the last good state. Registered with a limit of 1000 steps (20 s);
- ``render_mode="rgb_array"``: ``render()`` returns an (height, width, 3) uint8 frame drawn by
  the project's own figure code (the frames of ``ihmpc hopper draw``'s animations).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from ._ihmpc import Hopper, Offline

__all__ = ["HopperEnv"]

#: The standing pose: all angles zero, the foot sphere on the ground.
STANDING = np.array([0.0, 0.07, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


class HopperEnv(gymnasium.Env):
    """The planar hopper of the paper (§VII-B) as a gymnasium environment.

    ``HopperEnv(render_mode=None, *, offline=None, noise=0.1, target_speed=None,
    control_weight=0.01, width=480, height=480, **settings)``: ``settings`` are the plant's
    (:class:`ihmpc.Hopper`'s keyword settings, for example ``top_length=0.8``); ``offline`` an
    :class:`ihmpc.Offline` (or the path of one saved by ``Offline.save``) whose cycle the
    starts are drawn around and whose calibrated target speed the reward uses.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        offline: Offline | str | None = None,
        noise: float = 0.1,
        target_speed: float | None = None,
        control_weight: float = 0.01,
        width: int = 480,
        height: int = 480,
        **settings: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if not (np.isfinite(noise) and noise >= 0.0):
            raise ValueError(f"noise: must be finite and non-negative, got {noise}")
        if isinstance(offline, str):
            offline = Offline.load(offline)
        self.render_mode = render_mode
        self.plant = Hopper(**settings)
        self.offline = offline
        self.noise = float(noise)
        if target_speed is None:
            target_speed = offline.target_speed if offline is not None else 1.0
        self.target_speed = float(target_speed)
        self.control_weight = float(control_weight)
        # Checked once here rather than at every step.
        self.plant.task_cost(STANDING, np.zeros(2), target_speed=self.target_speed,
                             control_weight=self.control_weight)
        self.width = int(width)
        self.height = int(height)
        self.plant.render(STANDING, width=self.width, height=self.height)
        limit = self.plant.torque_limit
        bound = np.inf if limit is None else limit
        self.action_space = spaces.Box(-bound, bound, shape=(Hopper.nu,), dtype=np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(Hopper.nx,), dtype=np.float64)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.plant.time_step)}
        self._state = STANDING.copy()
        self._steps = 0

    @property
    def state(self) -> np.ndarray:
        """The current state (a copy), in the layout of §VII-B."""
        return self._state.copy()

    def _draw_start(self, family: str) -> np.ndarray:
        """A start of ``family`` drawn with the environment's generator."""
        rng = self.np_random
        if family == "cycle":
            if self.offline is None:
                raise ValueError('options["start"]: "cycle" needs the environment made with offline=...')
            states = self.offline.states
            x = states[rng.integers(len(states))].copy()
        elif family == "standing":
            x = STANDING.copy()
        else:
            raise ValueError(f'options["start"]: must be "standing" or "cycle", got {family!r}')
        x[2:5] += rng.uniform(-self.noise, self.noise, size=3)
        x[5:] += self.noise * rng.standard_normal(5)
        c = self.plant.clearance(x)
        if c < 0.0:
            x[1] -= c
        return x

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: the standing pose or a cycle state (§III-B) at a random phase,
        perturbed with the seeded generator, or ``options["state"]``."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"state", "start"}
        if unknown:
            raise ValueError(f"options: unknown keys {sorted(unknown)}; the options are 'state' and 'start'")
        if "state" in options:
            x = np.array(options["state"], dtype=np.float64)
            if x.shape != (Hopper.nx,):
                raise ValueError(f'options["state"]: expected shape (10,), got {x.shape}')
            self.plant.check_state(x)
        else:
            x = self._draw_start(options.get("start", "cycle" if self.offline is not None else "standing"))
        self._state = x
        self._steps = 0
        return self._state.copy(), {"time": 0.0}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One 20 ms step of the plant (eq. 1) under the torques ``action`` (clipped to the
        limit); the reward is minus the task's running cost (§VII-B) at the state and action."""
        u = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        x = self._state
        reward = -self.plant.task_cost(
            x, u, target_speed=self.target_speed, control_weight=self.control_weight
        )
        nxt = self.plant.step(x, u)
        terminated = Hopper.diverged(nxt)
        if not terminated:
            try:
                self.plant.check_state(nxt)
            except ValueError:
                terminated = True
        if not terminated:
            self._state = nxt
        self._steps += 1
        info = {"time": self._steps * self.plant.time_step}
        return self._state.copy(), float(reward), bool(terminated), False, info

    def render(self) -> np.ndarray | None:
        """The current pose as an (height, width, 3) uint8 frame (the project's figures of the
        hopper, Figs. 1, 4, 5)."""
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render mode: make the environment with render_mode='rgb_array'"
            )
            return None
        t = self._steps * self.plant.time_step
        return self.plant.render(self._state, width=self.width, height=self.height, label=f"t = {t:.2f} s")
