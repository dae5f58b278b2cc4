"""Draw `docs/images/timing.png`: what the robot executes, step by step, while a chunked
policy thinks, at 0, 50 and 400 ms of latency.

Run from the repository root: `python tools/make_timing_picture.py` (matplotlib). The
timelines are dexdash's own: the script steps `dexdash.rollout.timing.timed_actions` (the
episode loop's timing model) over a scripted policy of chunks of 8 actions (the bundled
demo's action horizon: a chunk runs 400 ms), so the picture says what the code does. Each
cell is a control step (50 ms): its colour is the chunk whose action runs, grey a step the
robot holds its last command (a stalled step); a triangle marks a request to the policy, a
bar the step its answer arrives.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dexdash.contract import ACTION_DIM, CONTROL_DT_S
from dexdash.rollout.timing import RowClock, TimingModel, timed_actions

CHUNK = 8
STEPS = 40
LATENCIES_MS = (0, 50, 400)
OUT = Path(__file__).resolve().parents[1] / "docs" / "images" / "timing.png"
HOLD = -1  # the tag of the env's hold command (before the first answer)


class _Chunks:
    """Chunks of `CHUNK` actions whose first value is the chunk's number."""

    def __init__(self) -> None:
        self.queue: deque[np.ndarray] = deque()
        self.chunks = 0

    def queued_actions(self, row: int) -> int:
        return len(self.queue)

    def take_queued(self, row: int) -> list[np.ndarray]:
        taken = list(self.queue)
        self.queue.clear()
        return taken

    def act_rows(self, rows: Sequence[int], obs: Sequence[object]) -> np.ndarray:
        if not self.queue:
            self.queue.extend(np.full(ACTION_DIM, float(self.chunks)) for _ in range(CHUNK))
            self.chunks += 1
        return np.stack([self.queue.popleft()])


def timeline(latency_ms: float) -> tuple[list[int], list[bool], list[int], list[int]]:
    """Each step's chunk (`HOLD` for the env's hold command), whether the robot held its
    last command, the steps a request was issued at and the steps an answer arrived at."""
    policy = _Chunks()
    clock = RowClock(
        TimingModel(latency_ms=latency_ms), CONTROL_DT_S, np.random.default_rng(0),
        lambda: np.full(ACTION_DIM, float(HOLD)),
    )  # fmt: skip
    chunks: list[int] = []
    stalled: list[bool] = []
    asked: list[int] = []
    arrived: list[int] = []
    for step in range(STEPS):
        due = clock.arrives_at if clock.in_flight is not None else None
        chunks_made, stalls = policy.chunks, clock.stalled_steps
        executed, _, _ = timed_actions(
            [clock], policy, lambda rows: (policy.act_rows(rows, [None]), None)
        )
        if policy.chunks > chunks_made:
            asked.append(step)
        if due == step:
            arrived.append(step)
        chunks.append(int(executed[0][0]))
        stalled.append(clock.stalled_steps > stalls)
    return chunks, stalled, asked, arrived


def main() -> None:
    colours = plt.get_cmap("tab10")
    fig, axes = plt.subplots(len(LATENCIES_MS), 1, figsize=(11, 1.3 * len(LATENCIES_MS) + 0.6))
    for ax, latency_ms in zip(axes, LATENCIES_MS, strict=True):
        chunks, stalled, asked, arrived = timeline(latency_ms)
        for step, chunk in enumerate(chunks):
            colour = (0.82, 0.82, 0.82) if stalled[step] else colours(chunk % 10)
            ax.add_patch(plt.Rectangle((step, 0), 0.94, 1, color=colour))
            if not stalled[step]:
                ax.text(step + 0.47, 0.5, str(chunk), ha="center", va="center", fontsize=7)
        ax.scatter([s + 0.47 for s in asked], [1.25] * len(asked), marker="v", color="black", s=22)
        for step in arrived:
            ax.plot([step - 0.03, step - 0.03], [-0.1, 1.1], color="black", lw=1.5)
        delay = TimingModel(latency_ms=latency_ms).delay_steps(latency_ms / 1000, CONTROL_DT_S)
        ax.set_title(
            f"{latency_ms} ms = {delay} control step(s) per request: {sum(stalled)} of {STEPS} "
            "steps stalled",
            loc="left", fontsize=9,
        )  # fmt: skip
        ax.set_xlim(0, STEPS)
        ax.set_ylim(-0.2, 1.5)
        ax.set_yticks([])
        ax.set_xticks(range(0, STEPS + 1, 4))
        for side in ("top", "right", "left"):
            ax.spines[side].set_visible(False)
    axes[-1].set_xlabel(
        f"control step ({1000 * CONTROL_DT_S:g} ms); number: the chunk whose action runs; "
        "grey: the robot holds its last command; ▼ request; | its answer arrives"
    )
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=130)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
