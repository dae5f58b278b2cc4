"""The MuJoCo `BimanualEnv` as stand-in hardware behind a robot agent.

It runs the simulator in the agent process, so the whole network path (protocol, timing,
safety, e-stop, lost connections) is exercised for real without a robot. `latency_s` delays
every observation after it is captured (a slow camera or bus: the observation the client
gets is that much older); `obs_noise` adds Gaussian noise of that standard deviation to the
positions and hand joints it reports (quaternions stay exact), drawn from the episode's seed:
the plan transform `dexdash.transforms.ObservationNoise`, applied here, in the agent, so
that the observation leaves it noisy as a real sensor's would.
Simulated time advances only with commands: while the agent holds, the scene stands still.
Its readings are low-dim; the agent's `sim` camera source renders its scene (`scene()`).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from dexdash.robot.drivers.base import DriverObservation
from dexdash.transforms import ObservationNoise

if TYPE_CHECKING:
    import mujoco


class SimDriver:
    """A `BimanualEnv` of `task`, commanded in the radians hand convention."""

    name = "sim"

    def __init__(
        self, task: str = "lift_box", *, latency_s: float = 0.0, obs_noise: float = 0.0
    ) -> None:
        for label, value in (("latency_s", latency_s), ("obs_noise", obs_noise)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{label} must be a number >= 0; got {value!r}")
        self.task = task
        self.latency_s = float(latency_s)
        self.obs_noise = float(obs_noise)
        self._noise = ObservationNoise(std=self.obs_noise)
        from dexdash.sim import BimanualEnv

        self._env = BimanualEnv(task, hand_convention="radians", real=True)
        self._rng = np.random.default_rng()
        self._obs = self._env.get_observation()

    @property
    def model_xml(self) -> str:
        return self._env.model_xml

    @property
    def obs_keys(self) -> tuple[str, ...]:
        return tuple(self._obs)

    def scene(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """The scene's model and data as they are now (what the sim cameras render)."""
        return self._env.model, self._env.data

    def reset(self, seed: int | None) -> None:
        if seed is not None:
            self._env.seed(seed)
        self._rng = np.random.default_rng(seed)
        self._obs = self._env.reset()

    def apply(self, command: np.ndarray) -> None:
        self._obs = self._env.step(command)[0]

    def hold(self) -> np.ndarray:
        return self._env.hold_action()

    def observe(self) -> DriverObservation:
        captured = time.monotonic()
        values = {k: np.array(v, copy=True) for k, v in self._obs.items()}
        values = dict(self._noise.observation(values, self._rng))
        state = np.asarray(self._env.get_state()["states"], dtype=np.float64)
        if self.latency_s > 0:
            time.sleep(self.latency_s)
        return DriverObservation(values=values, state=state, captured_s=captured)

    def reset_to(self, state: np.ndarray) -> None:
        self._obs = self._env.reset_to({"states": state})

    def close(self) -> None:
        self._env.close()
