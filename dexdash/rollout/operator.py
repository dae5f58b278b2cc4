"""The person in the loop of a real-robot episode: ready?, stop, success?, continue?

`run_episode` asks an `Operator` to confirm each real-robot episode before it starts, polls
`should_stop()` once before every step, and asks for the success label when it ends.
`StdinOperator` prompts on the terminal as DexCap's `run_trained_agent.py` does;
`ScriptedOperator` answers from a list (tests, scripted sessions); the server answers from
the browser. Ctrl-C stops a real-robot episode whichever operator runs it (`SigintStop`).
"""

from __future__ import annotations

import re
import signal
import sys
import threading
from collections.abc import Callable, Iterable
from types import FrameType, TracebackType
from typing import Protocol, TextIO, runtime_checkable

from dexdash.errors import DexdashError

READY_PROMPT = "ready for next eval?"
SUCCESS_PROMPT = "success? (y/n)"
CONTINUE_PROMPT = "continue? (y/n)"

_YES = ("y", "yes")
_NO = ("n", "no")
_STOP_RE = re.compile(r"stop(?:\s+after\s+(\d+))?")


class OperatorError(DexdashError, RuntimeError):
    """The operator cannot answer: no terminal, stdin closed, or a script that does not fit."""


class OperatorAbort(OperatorError):
    """The operator declined to start an episode; the run ends."""


@runtime_checkable
class Operator(Protocol):
    """Answers the prompts of real-robot episodes."""

    def confirm_ready(self, index: int) -> bool:
        """`ready for next eval?` before episode `index`; False declines (the run ends)."""
        ...

    def should_stop(self) -> bool:
        """Polled once before every step of a real-robot episode; True stops it there."""
        ...

    def label_success(self, index: int) -> bool | None:
        """`success? (y/n)` once episode `index` has ended; None when no label will come
        (the run was cancelled while asking): the episode is kept, unlabelled."""
        ...

    def confirm_env_mismatch(self, expected: str, got: str) -> bool:
        """`continue? (y/n)` when the checkpoint's env `got` is not the `expected` env."""
        ...


def _mismatch_message(expected: str, got: str) -> str:
    return f"warning: the checkpoint was trained for env {got!r}, not {expected!r}"


class StdinOperator:
    """Prompts on the terminal: enter (or y) = ready, y/n for the rest, Ctrl-C stops.

    Without `input_fn`, answers are read from `stream` (default `sys.stdin`), which must be a
    terminal: otherwise the constructor fails at once, before any robot moves. Any answer but
    y/n (or enter at the ready prompt) is asked again; end of input is an `OperatorError`.
    """

    def __init__(
        self,
        input_fn: Callable[[str], str] | None = None,
        stream: TextIO | None = None,
    ) -> None:
        self._stream = sys.stdin if stream is None else stream
        if input_fn is None and not _is_terminal(self._stream):
            raise OperatorError(
                "a real-robot run needs a terminal or the server: stdin is not a terminal, "
                "so nobody can answer 'ready for next eval?' and 'success? (y/n)'; run it "
                "in a terminal, submit it to `dexdash serve` and answer in the browser, or "
                "script the answers"
            )
        self._input_fn = input_fn

    def _read(self, prompt: str) -> str:
        try:
            if self._input_fn is not None:
                return self._input_fn(prompt)
            if self._stream is sys.stdin:
                return input(prompt)
            sys.stdout.write(prompt)
            sys.stdout.flush()
            line = self._stream.readline()
            if not line:
                raise EOFError
            return line.rstrip("\r\n")
        except EOFError:
            raise OperatorError(
                f"stdin closed (end of input) while waiting for an answer to {prompt.strip()!r}"
            ) from None

    def _ask(self, prompt: str, *, enter_means_yes: bool = False) -> bool:
        valid = "enter or y for yes, n for no" if enter_means_yes else "y or n"
        while True:
            answer = self._read(f"{prompt} ").strip().lower()
            if answer in _YES or (enter_means_yes and answer == ""):
                return True
            if answer in _NO:
                return False
            print(f"please answer {valid} (got {answer!r})", file=sys.stderr)

    def confirm_ready(self, index: int) -> bool:
        return self._ask(READY_PROMPT, enter_means_yes=True)

    def should_stop(self) -> bool:
        """Always False: the terminal's stop is Ctrl-C, which `run_episode` turns into a stop."""
        return False

    def label_success(self, index: int) -> bool:
        return self._ask(SUCCESS_PROMPT)

    def confirm_env_mismatch(self, expected: str, got: str) -> bool:
        print(_mismatch_message(expected, got), file=sys.stderr)
        return self._ask(CONTINUE_PROMPT)


def _is_terminal(stream: TextIO | None) -> bool:
    try:
        return stream is not None and stream.isatty()
    except (AttributeError, ValueError):
        return False


class ScriptedOperator:
    """Answers the prompts from a list, in order: how a session is automated.

    Answers: `True` / `"y"` / `"yes"` and `False` / `"n"` / `"no"` for any prompt, `""`
    (enter) for the ready prompt, and `"stop"` or `"stop after N"` to stop the running
    episode once it has taken N steps (`"stop"`: before its first step). A stop answer sits
    between an episode's ready and success answers, e.g. `["", "stop after 3", "y"]`. An
    answer that does not fit the prompt, a stop the episode ends before reaching, or running
    out of answers is an `OperatorError`. `asked` lists the prompts asked so far.
    """

    def __init__(self, answers: Iterable[str | bool]) -> None:
        self._answers: list[bool | str | int] = [self._parse(a) for a in answers]
        self._next = 0
        self._polls = 0
        self.asked: list[str] = []

    @staticmethod
    def _parse(answer: str | bool) -> bool | str | int:
        """bool for yes/no, "" for enter, int N for a stop after N steps."""
        if isinstance(answer, bool):
            return answer
        if not isinstance(answer, str):
            raise ValueError(
                f"operator answer {answer!r} has type {type(answer).__name__}; answers are "
                "bool or str"
            )
        text = answer.strip().lower()
        if text in _YES:
            return True
        if text in _NO:
            return False
        if text == "":
            return ""
        stop = _STOP_RE.fullmatch(text)
        if stop:
            return int(stop.group(1) or 0)
        raise ValueError(
            f"operator answer {answer!r} is not one of: y, yes, n, no, '' (enter), "
            "stop, stop after N"
        )

    @property
    def remaining(self) -> int:
        """Answers not used yet."""
        return len(self._answers) - self._next

    def _peek(self) -> bool | str | int | None:
        return self._answers[self._next] if self._next < len(self._answers) else None

    def _is_stop(self, answer: object) -> bool:
        return isinstance(answer, int) and not isinstance(answer, bool)

    def _take(self, prompt: str, *, enter_means_yes: bool = False) -> bool:
        self.asked.append(prompt)
        answer = self._peek()
        if answer is None:
            raise OperatorError(
                f"the operator script ran out of answers at {prompt!r} "
                f"(after {len(self._answers)} answers)"
            )
        if self._is_stop(answer):
            raise OperatorError(
                f"the operator script says 'stop after {answer}' (answer {self._next}) but "
                f"the episode ended after {self._polls} step(s), at {prompt!r}"
            )
        if answer == "" and not enter_means_yes:
            raise OperatorError(
                f"the operator script answers '' (enter) to {prompt!r} (answer {self._next}); "
                "that prompt takes y or n"
            )
        self._next += 1
        return True if answer == "" else bool(answer)

    def confirm_ready(self, index: int) -> bool:
        self._polls = 0
        return self._take(READY_PROMPT, enter_means_yes=True)

    def should_stop(self) -> bool:
        answer = self._peek()
        if isinstance(answer, int) and self._is_stop(answer) and self._polls >= answer:
            self._next += 1
            return True
        self._polls += 1
        return False

    def label_success(self, index: int) -> bool:
        return self._take(SUCCESS_PROMPT)

    def confirm_env_mismatch(self, expected: str, got: str) -> bool:
        return self._take(CONTINUE_PROMPT)


class SigintStop:
    """While active, the first Ctrl-C sets `pressed` (the episode stops before its next
    step); a second one raises KeyboardInterrupt, ending the run. The previous SIGINT
    handler is restored on exit. Outside the main thread, or where SIGINT is ignored (pool
    workers), nothing is installed.
    """

    def __init__(self) -> None:
        self.pressed = False
        self._previous: Callable[[int, FrameType | None], object] | int | None = None
        self._installed = False

    def __enter__(self) -> SigintStop:
        if threading.current_thread() is threading.main_thread():
            previous = signal.getsignal(signal.SIGINT)
            if previous is not None and previous != signal.SIG_IGN:
                self._previous = previous
                signal.signal(signal.SIGINT, self._on_sigint)
                self._installed = True
        return self

    def _on_sigint(self, signum: int, frame: FrameType | None) -> None:
        if self.pressed:
            raise KeyboardInterrupt
        self.pressed = True
        print(
            "Ctrl-C: stopping the episode before its next step (Ctrl-C again ends the run)",
            file=sys.stderr,
        )

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)
            self._installed = False
