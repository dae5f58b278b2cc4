"""The agent's rate and deadline rules (for actions and camera frames), and the episode
timing figures, with explicit times."""

from __future__ import annotations

import json
import math

import pytest

from dexdash.robot.episode_timing import EpisodeTiming, TimingRecorder, with_robot_stats
from dexdash.robot.timing import ActionDeadline, RateLimiter


class Clock:
    """Time that moves only when told to (or when slept)."""

    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


def test_the_rate_limiter_sleeps_to_the_next_tick():
    clock = Clock()
    rate = RateLimiter(0.05, clock=clock, sleep=clock.sleep)
    rate.restart()
    clock.now += 0.01  # the step's work took 10 ms
    assert rate.wait() == pytest.approx(0.04)
    clock.now += 0.02
    assert rate.wait() == pytest.approx(0.03)
    assert clock.now == pytest.approx(100.1)


def test_a_late_step_restarts_the_grid_without_a_burst():
    clock = Clock()
    rate = RateLimiter(0.05, clock=clock, sleep=clock.sleep)
    rate.restart()
    clock.now += 0.2  # a slow policy: four periods
    assert rate.wait() == 0.0
    clock.now += 0.01
    assert rate.wait() == pytest.approx(0.04)  # a full period from the late step


def test_an_action_past_its_deadline_is_late():
    deadline = ActionDeadline(0.05)
    obs = deadline.stamp(10.0)
    on_time = deadline.judge(obs, 10.049)
    assert (on_time.late, on_time.stale, on_time.dropped) == (False, False, False)
    assert on_time.age_s == pytest.approx(0.049)
    late = deadline.judge(obs, 10.3)
    assert late.late and late.dropped and late.age_s == pytest.approx(0.3)


def test_an_action_for_an_older_observation_is_stale():
    deadline = ActionDeadline(0.05)
    first = deadline.stamp(10.0)
    deadline.stamp(10.05)
    verdict = deadline.judge(first, 10.06)
    assert verdict.stale and verdict.dropped
    unknown = deadline.judge(999, 10.06)
    assert math.isinf(unknown.age_s) and unknown.late


def test_a_frame_older_than_the_deadline_when_sent_makes_its_action_late():
    deadline = ActionDeadline(0.1)
    captured = {"agentview_image": 10.0, "right_wrist_image": 10.05, "pointcloud": 10.0}
    assert deadline.late_keys(captured, 10.1) == ()  # exactly at the bound is on time
    assert deadline.late_keys(captured, 10.12) == ("agentview_image", "pointcloud")
    # The observation is stamped with its oldest reading and marked: its action is late
    # however fast it comes back.
    obs = deadline.stamp(10.0, late_frame=True)
    verdict = deadline.judge(obs, 10.13)
    assert verdict.late and verdict.late_frame and verdict.dropped
    assert verdict.age_s == pytest.approx(0.13)
    fresh = deadline.judge(deadline.stamp(10.1), 10.13)
    assert not (fresh.dropped or fresh.late_frame)


def test_the_recorder_counts_drops_latency_and_clamps():
    recorder = TimingRecorder()
    clamps = {"workspace": 0, "speed": 0, "hand": 0}
    recorder.record({"dropped": False, "age_s": 0.01, "clamped": clamps}, 0.05)
    recorder.record({"dropped": True, "age_s": 0.31, "clamped": {**clamps, "workspace": 2}}, 0.4)
    recorder.record({"dropped": True, "age_s": float("inf"), "clamped": {**clamps, "hand": 1}}, 0.4)
    recorder.record_frames([0.02, 0.03], late=False)
    recorder.record_frames([], late=False)  # an observation without camera frames
    recorder.record_frames([0.3], late=True)
    recorder.mark_connection_lost()
    timing = recorder.result()
    assert (timing.late_frames, timing.frame_age_s) == (1, (0.03, 0.3))
    assert timing.row()["late_frames"] == 1
    assert timing.row()["frame_age_mean_s"] == pytest.approx(0.165)
    assert (timing.steps, timing.late_dropped) == (3, 2)
    assert timing.obs_to_action_s == (0.01, 0.31)
    assert timing.obs_to_action_mean_s == pytest.approx(0.16)
    assert (timing.clamped_workspace, timing.clamped_hand, timing.connection_lost) == (2, 1, True)
    recorder.start()
    assert recorder.result() == EpisodeTiming()


def test_robot_stats_join_the_aggregate():
    stats = {"Success_Rate": 0.5, "episodes": [{"index": 0}, {"index": 1}, {"index": 2}]}
    timings = {
        0: EpisodeTiming(steps=4, late_dropped=4, obs_to_action_s=(0.3,) * 4, clamped_speed=1),
        2: EpisodeTiming(
            steps=2, obs_to_action_s=(0.01, 0.03), estopped=True, late_frames=2,
            frame_age_s=(0.2, 0.2),
        ),
    }  # fmt: skip
    out = with_robot_stats(stats, timings)
    assert out["Robot_Late_Frames"] == 2 and out["Robot_Frame_Age_P95_s"] == pytest.approx(0.2)
    assert out["Success_Rate"] == 0.5
    assert out["Robot_Late_Actions_Dropped"] == 4
    assert out["Robot_Late_Action_Rate"] == pytest.approx(4 / 6)
    assert out["Robot_Obs_To_Action_Latency_Mean_s"] == pytest.approx(1.24 / 6)
    assert out["Robot_Clamps"] == {"workspace": 0, "speed": 1, "hand": 0}
    assert out["Robot_EStopped_Episodes"] == 1
    rows = out["episodes"]
    assert rows[0]["robot"]["late_actions_dropped"] == 4
    assert "robot" not in rows[1]
    assert rows[2]["robot"]["estopped"] is True
    assert "robot" not in stats["episodes"][0]  # the input is left as it was
    # a dropped late action is a held step, as a simulated run's timing model counts it
    assert [row.get("stalled_steps") for row in rows] == [4, None, 0]
    assert out["Stalled_Steps"] == 2.0 and "real robot" in out["Latency_Model"]


def test_episode_timing_round_trips_through_json():
    timing = EpisodeTiming(
        steps=2, late_dropped=1, obs_to_action_s=(0.1, 0.2), round_trip_s=(0.05,),
        late_frames=1, frame_age_s=(0.01, 0.15),
    )  # fmt: skip
    assert EpisodeTiming.from_json(json.loads(json.dumps(timing.to_json()))) == timing
