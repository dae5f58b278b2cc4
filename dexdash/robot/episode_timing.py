"""Per-episode timing and safety figures of a real-robot episode, and their aggregate.

`RealBimanualEnv.episode_timing()` returns an `EpisodeTiming` once an episode has ended;
`with_robot_stats(stats, {index: timing})` adds the figures to the stats dict of
`dexdash.rollout.aggregate` (each episode's row gets a `robot` entry, the run gets
`Robot_*` keys), so `dexdash eval --json_path` and a server's stats.json carry them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


def _mean(values: tuple[float, ...]) -> float:
    return float(np.mean(values)) if values else 0.0


def _p95(values: tuple[float, ...]) -> float:
    return float(np.percentile(values, 95)) if values else 0.0


@dataclass(frozen=True)
class EpisodeTiming:
    """What the agent reported about one episode's steps.

    `obs_to_action_s` holds, per step, the age of the observation an action answered when
    the action reached the agent (agent clock: policy time, network both ways and any
    sensor latency); `late_dropped` counts actions the agent dropped for being past their
    deadline (those that answered an observation with a late camera frame included).
    `round_trip_s` is send-to-reply on the client's clock. `frame_age_s` holds, per
    observation with camera frames, its oldest frame's age when the agent sent it;
    `late_frames` counts the observations whose frame was then already past the deadline.
    `clamped_*` count the safety filter's clamps; `estopped` / `connection_lost` say how the
    episode was cut.
    """

    steps: int = 0
    late_dropped: int = 0
    obs_to_action_s: tuple[float, ...] = ()
    round_trip_s: tuple[float, ...] = ()
    late_frames: int = 0
    frame_age_s: tuple[float, ...] = ()
    clamped_workspace: int = 0
    clamped_speed: int = 0
    clamped_hand: int = 0
    estopped: bool = False
    connection_lost: bool = False

    @property
    def obs_to_action_mean_s(self) -> float:
        return _mean(self.obs_to_action_s)

    @property
    def obs_to_action_p95_s(self) -> float:
        return _p95(self.obs_to_action_s)

    def to_json(self) -> dict[str, Any]:
        """Every field, samples included (what a store keeps; `from_json` reads it back)."""
        return {
            **{name: getattr(self, name) for name in self.__dataclass_fields__},
            "obs_to_action_s": list(self.obs_to_action_s),
            "round_trip_s": list(self.round_trip_s),
            "frame_age_s": list(self.frame_age_s),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> EpisodeTiming:
        values = {name: data[name] for name in cls.__dataclass_fields__ if name in data}
        for name in ("obs_to_action_s", "round_trip_s", "frame_age_s"):
            values[name] = tuple(float(x) for x in values.get(name, ()))
        return cls(**values)

    def row(self) -> dict[str, Any]:
        """The episode's figures as plain JSON values."""
        return {
            "steps": self.steps,
            "late_actions_dropped": self.late_dropped,
            "obs_to_action_latency_mean_s": self.obs_to_action_mean_s,
            "obs_to_action_latency_p95_s": self.obs_to_action_p95_s,
            "round_trip_mean_s": _mean(self.round_trip_s),
            "late_frames": self.late_frames,
            "frame_age_mean_s": _mean(self.frame_age_s),
            "frame_age_p95_s": _p95(self.frame_age_s),
            "clamped_workspace": self.clamped_workspace,
            "clamped_speed": self.clamped_speed,
            "clamped_hand": self.clamped_hand,
            "estopped": self.estopped,
            "connection_lost": self.connection_lost,
        }


class TimingRecorder:
    """Collects the step replies of one episode into an `EpisodeTiming`."""

    def __init__(self) -> None:
        self.start()

    def start(self) -> None:
        self._steps = self._late = self._ws = self._speed = self._hand = 0
        self._late_frames = 0
        self._ages: list[float] = []
        self._round_trips: list[float] = []
        self._frame_ages: list[float] = []
        self._estopped = self._lost = False

    def record(self, step: Mapping[str, Any], round_trip_s: float) -> None:
        """One step reply's `step` map (see `dexdash.robot.protocol`)."""
        self._steps += 1
        self._late += bool(step["dropped"])
        age = float(step["age_s"])
        if math.isfinite(age):
            self._ages.append(age)
        self._round_trips.append(float(round_trip_s))
        clamped = step["clamped"]
        self._ws += int(clamped["workspace"])
        self._speed += int(clamped["speed"])
        self._hand += int(clamped["hand"])

    def record_frames(self, frame_ages_s: Sequence[float], *, late: bool) -> None:
        """One observation's camera frames: their ages when sent, and whether one was late."""
        if frame_ages_s:
            self._frame_ages.append(float(max(frame_ages_s)))
        self._late_frames += bool(late)

    def mark_estopped(self) -> None:
        self._estopped = True

    def mark_connection_lost(self) -> None:
        self._lost = True

    def result(self) -> EpisodeTiming:
        return EpisodeTiming(
            steps=self._steps,
            late_dropped=self._late,
            obs_to_action_s=tuple(self._ages),
            round_trip_s=tuple(self._round_trips),
            late_frames=self._late_frames,
            frame_age_s=tuple(self._frame_ages),
            clamped_workspace=self._ws,
            clamped_speed=self._speed,
            clamped_hand=self._hand,
            estopped=self._estopped,
            connection_lost=self._lost,
        )


def robot_stats(timings: Mapping[int, EpisodeTiming]) -> dict[str, Any]:
    """The run's robot figures over every episode (latency percentiles over every step)."""
    values = list(timings.values())
    ages = tuple(a for t in values for a in t.obs_to_action_s)
    frame_ages = tuple(a for t in values for a in t.frame_age_s)
    steps = sum(t.steps for t in values)
    late = sum(t.late_dropped for t in values)
    return {
        "Robot_Obs_To_Action_Latency_Mean_s": _mean(ages),
        "Robot_Obs_To_Action_Latency_P95_s": _p95(ages),
        "Robot_Late_Actions_Dropped": late,
        "Robot_Late_Action_Rate": late / steps if steps else 0.0,
        "Robot_Late_Frames": sum(t.late_frames for t in values),
        "Robot_Frame_Age_P95_s": _p95(frame_ages),
        "Robot_Clamps": {
            "workspace": sum(t.clamped_workspace for t in values),
            "speed": sum(t.clamped_speed for t in values),
            "hand": sum(t.clamped_hand for t in values),
        },
        "Robot_EStopped_Episodes": sum(t.estopped for t in values),
        "Robot_Connection_Lost_Episodes": sum(t.connection_lost for t in values),
    }


def with_robot_stats(
    stats: Mapping[str, Any], timings: Mapping[int, EpisodeTiming]
) -> dict[str, Any]:
    """`stats` (from `dexdash.rollout.aggregate`) with the robot figures added: `Robot_*`
    keys for the run and a `robot` entry in each episode row that has a timing."""
    out = {**stats, **robot_stats(timings)}
    out["episodes"] = [
        {**row, "robot": timings[row["index"]].row()} if row["index"] in timings else dict(row)
        for row in stats.get("episodes", [])
    ]
    # A late action the agent dropped is a step the robot held: what a simulated run's
    # timing model counts as stalled (`dexdash.rollout.timing`), so both report alike.
    for row in out["episodes"]:
        if row["index"] in timings:
            row["stalled_steps"] = timings[row["index"]].late_dropped
    out["Stalled_Steps"] = sum(t.late_dropped for t in timings.values()) / max(1, len(timings))
    out["Latency_Model"] = "real robot: the late actions the robot agent dropped"
    return out
