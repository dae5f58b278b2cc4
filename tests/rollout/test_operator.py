"""Real-robot episodes: operator prompts, early stops, Ctrl-C, stdin and scripted operators."""

from __future__ import annotations

import io
import signal
from collections.abc import Sequence

import numpy as np
import pytest

from dexdash.contract import OBS_EEF_HAND, OBS_EEF_POS, OBS_EEF_QUAT
from dexdash.env import make_env
from dexdash.errors import DexdashError
from dexdash.rollout import (
    CONTINUE_PROMPT,
    READY_PROMPT,
    SUCCESS_PROMPT,
    Operator,
    OperatorAbort,
    OperatorError,
    ScriptedOperator,
    StdinOperator,
    run_episode,
)


class HoldPolicy:
    """Commands the observed palm poses and hand joints; presses Ctrl-C on given calls."""

    def __init__(self, ctrl_c_at: Sequence[int] = ()) -> None:
        self.ctrl_c_at = list(ctrl_c_at)
        self.calls = 0
        self.started = 0

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        self.started += 1
        self.calls = 0

    def __call__(self, obs) -> np.ndarray:
        for _ in range(self.ctrl_c_at.count(self.calls)):
            signal.raise_signal(signal.SIGINT)
        self.calls += 1
        return np.concatenate([obs[OBS_EEF_POS], obs[OBS_EEF_QUAT], obs[OBS_EEF_HAND]])

    def act_batch(self, obs_list) -> np.ndarray:
        return np.stack([self(o) for o in obs_list])


def answers(*replies: str):
    """An input function that replies in turn and records the prompts it was shown."""
    prompts: list[str] = []
    queue = list(replies)

    def input_fn(prompt: str) -> str:
        prompts.append(prompt)
        if not queue:
            raise EOFError
        return queue.pop(0)

    return input_fn, prompts


@pytest.fixture
def real_env():
    e = make_env("lift_box", seed=0, real=True)
    yield e
    e.close()


def test_scripted_ready_stop_label(real_env):
    operator = ScriptedOperator(["", "stop after 3", "y"])
    assert isinstance(operator, Operator)
    r = run_episode(real_env, HoldPolicy(), horizon=20, seed=0, index=4, operator=operator)
    s = r.stats
    assert s.stopped_early and s.horizon == 3 and len(r.trajectory) == 3
    assert s.success and s.label_source == "operator" and not s.exception
    assert s.robomimic()["Success_Rate"] == 1.0
    assert operator.asked == [READY_PROMPT, SUCCESS_PROMPT]
    assert operator.remaining == 0


def test_real_episode_runs_to_the_horizon_and_takes_a_no(real_env):
    operator = ScriptedOperator([True, False])
    r = run_episode(real_env, HoldPolicy(), horizon=5, seed=0, operator=operator)
    assert r.stats.horizon == 5 and not r.stats.stopped_early
    assert not r.stats.success and r.stats.label_source == "operator"


class NoLabel(ScriptedOperator):
    """Confirms the episode, then gives no label (the run was cancelled while it asked)."""

    def label_success(self, index: int) -> bool | None:
        return None


def test_an_episode_that_gets_no_label_is_kept_unlabelled(real_env):
    r = run_episode(real_env, HoldPolicy(), horizon=5, seed=0, operator=NoLabel([True]))
    assert len(r.trajectory) == 5 and r.stats.horizon == 5
    assert r.stats.unlabelled and r.stats.label_source == "unlabelled"
    assert r.stats.row()["success"] is None and "success" not in r.stats.hdf5_attrs()


def test_several_episodes_from_one_script(real_env):
    operator = ScriptedOperator(["", "stop", "n", "y", "stop after 2", "yes", "", "y"])
    steps = [
        run_episode(real_env, HoldPolicy(), horizon=4, seed=i, index=i, operator=operator)
        for i in range(3)
    ]
    assert [r.stats.horizon for r in steps] == [0, 2, 4]
    assert [r.stats.success for r in steps] == [False, True, True]
    assert [r.stats.stopped_early for r in steps] == [True, True, False]


def test_real_env_without_an_operator_is_refused(real_env):
    with pytest.raises(ValueError, match="need an operator"):
        run_episode(real_env, HoldPolicy(), horizon=3, seed=0)


def test_declining_ready_aborts_before_anything_moves(real_env):
    policy = HoldPolicy()
    with pytest.raises(OperatorAbort, match="declined to start episode 2"):
        run_episode(real_env, policy, horizon=3, seed=0, index=2, operator=ScriptedOperator(["n"]))
    assert policy.started == 0
    assert isinstance(OperatorAbort("x"), DexdashError)


@pytest.fixture
def interactive_sigint():
    """SIGINT as an interactive terminal delivers it: a shell that starts a process in the
    background (CI runners often do) leaves it ignored, and Ctrl-C would never arrive."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.usefixtures("interactive_sigint")
def test_ctrl_c_stops_the_episode_and_asks_for_its_label(real_env, capsys):
    before = signal.getsignal(signal.SIGINT)
    operator = ScriptedOperator(["", "y"])
    r = run_episode(real_env, HoldPolicy(ctrl_c_at=[2]), horizon=20, seed=0, operator=operator)
    assert r.stats.stopped_early and r.stats.horizon == 3
    assert r.stats.success and r.stats.label_source == "operator"
    assert operator.asked == [READY_PROMPT, SUCCESS_PROMPT]
    assert "Ctrl-C" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGINT) is before
    # The run goes on: the next episode runs normally.
    r2 = run_episode(
        real_env, HoldPolicy(), horizon=2, seed=1, operator=ScriptedOperator(["", "n"])
    )
    assert r2.stats.horizon == 2 and not r2.stats.stopped_early


@pytest.mark.usefixtures("interactive_sigint")
def test_second_ctrl_c_ends_the_run(real_env):
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        run_episode(
            real_env,
            HoldPolicy(ctrl_c_at=[1, 1]),
            horizon=20,
            seed=0,
            operator=ScriptedOperator(["", "y"]),
        )
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.usefixtures("interactive_sigint")
def test_ctrl_c_outside_an_episode_still_interrupts(real_env):
    run_episode(real_env, HoldPolicy(), horizon=1, seed=0, operator=ScriptedOperator(["", "y"]))
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)


def test_stdin_operator_without_a_terminal_fails_at_once():
    with pytest.raises(OperatorError, match="a real-robot run needs a terminal or the server"):
        StdinOperator(stream=io.StringIO("y\n"))


def test_stdin_operator_reasks_until_y_or_n(capsys):
    input_fn, prompts = answers("maybe", "Y")
    assert StdinOperator(input_fn=input_fn).label_success(0) is True
    assert [p.strip() for p in prompts] == [SUCCESS_PROMPT, SUCCESS_PROMPT]
    assert "please answer y or n" in capsys.readouterr().err


def test_stdin_operator_prompts():
    input_fn, prompts = answers("", "n", "x", "y", "no")
    operator = StdinOperator(input_fn=input_fn, stream=io.StringIO())
    assert operator.confirm_ready(0) is True
    assert operator.confirm_ready(1) is False
    assert operator.confirm_env_mismatch("real_lift_box", "pick_place") is True
    assert operator.label_success(1) is False
    assert operator.should_stop() is False
    assert [p.strip() for p in prompts] == [
        READY_PROMPT,
        READY_PROMPT,
        CONTINUE_PROMPT,
        CONTINUE_PROMPT,
        SUCCESS_PROMPT,
    ]


def test_stdin_operator_end_of_input_is_an_error():
    input_fn, _ = answers()
    with pytest.raises(OperatorError, match=r"end of input.*success\? \(y/n\)"):
        StdinOperator(input_fn=input_fn).label_success(0)


def test_stdin_operator_drives_a_real_episode(real_env):
    input_fn, prompts = answers("", "y")
    r = run_episode(
        real_env, HoldPolicy(), horizon=3, seed=0, operator=StdinOperator(input_fn=input_fn)
    )
    assert r.stats.success and r.stats.label_source == "operator" and r.stats.horizon == 3
    assert [p.strip() for p in prompts] == [READY_PROMPT, SUCCESS_PROMPT]


@pytest.mark.parametrize("bad", ["maybe", "stop after -1", 3, None])
def test_scripted_operator_rejects_bad_answers_up_front(bad):
    with pytest.raises(ValueError, match="operator answer"):
        ScriptedOperator(["", bad])


def test_scripted_operator_mismatches_are_errors(real_env):
    with pytest.raises(OperatorError, match="ran out of answers"):
        ScriptedOperator([]).confirm_ready(0)
    with pytest.raises(OperatorError, match="takes y or n"):
        ScriptedOperator([""]).label_success(0)
    with pytest.raises(OperatorError, match=r"'stop after 9'.*ended after 4 step"):
        run_episode(
            real_env,
            HoldPolicy(),
            horizon=4,
            seed=0,
            operator=ScriptedOperator(["", "stop after 9", "y"]),
        )
    assert ScriptedOperator([False]).confirm_env_mismatch("a", "b") is False
