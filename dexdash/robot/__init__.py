"""The real-robot bridge: a robot agent beside the hardware, and the env that drives it.

- `dexdash robot-agent --driver sim|deoxys_leap` runs `agent.RobotAgent` (network side)
  around `control.RobotControl` (the robot side); protocol in `protocol`, limits in
  `safety`, rate and deadline in `timing`, drivers in `drivers`, hardware conversions in
  `hardware`. Camera sources (`--camera_source sim|realsense`) in `cameras` and
  `realsense`; the images and point clouds built from their frames in `camera_obs`.
- `RealBimanualEnv("HOST:PORT", task=...)` is the env contract over that connection;
  `dexdash.env.make_env_from_args` builds it when env_kwargs hold `robot`.
- `estop(address)`, `release(address)`, `status(address)`: one-shot monitor calls.
- `with_robot_stats(stats, timings)`: episode timing figures into the stats dict.

Names are imported on first use, so `import dexdash.robot` stays cheap (the CLI and
`dexdash.spec` import its address parser).
"""

from __future__ import annotations

from dexdash._lazy import lazy_exports

__all__ = [
    "AgentStatus",
    "EpisodeTiming",
    "RealBimanualEnv",
    "RobotConnectionError",
    "RobotEStopped",
    "RobotError",
    "estop",
    "release",
    "status",
    "with_robot_stats",
]

_HOMES = {
    "AgentStatus": "dexdash.robot.client",
    "estop": "dexdash.robot.client",
    "release": "dexdash.robot.client",
    "status": "dexdash.robot.client",
    "EpisodeTiming": "dexdash.robot.episode_timing",
    "with_robot_stats": "dexdash.robot.episode_timing",
    "RealBimanualEnv": "dexdash.robot.real_env",
    "RobotConnectionError": "dexdash.robot.errors",
    "RobotEStopped": "dexdash.robot.errors",
    "RobotError": "dexdash.robot.errors",
}

__getattr__, __dir__ = lazy_exports(__name__, _HOMES)
