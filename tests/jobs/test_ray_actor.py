"""`dexdash.jobs.ray_actor` in this process: an `EpisodeActor` driven as the server drives
it through Ray (load a job, run a batch whose indices are handed out one by one), and the
relay that holds its viewer frames until the server reads them."""

from __future__ import annotations

import concurrent.futures
import socket

import pytest

from dexdash.jobs.ray_actor import EpisodeActor
from dexdash.jobs.ray_wire import Finished, NeedIndex
from dexdash.rollout.batch import SIM_THREADS_ENV
from dexdash.rollout.plan import RunPlan
from tests.helpers.jobs import ENV_ARGS
from tests.helpers.waiting import wait_for


@pytest.mark.parametrize("cpus", [1, 2.0, 3.5])
def test_a_batch_on_an_actor_steps_its_envs_on_the_cpus_it_was_given(monkeypatch, cpus):
    monkeypatch.delenv(SIM_THREADS_ENV, raising=False)
    pools: list[int] = []

    class CountingPool(concurrent.futures.ThreadPoolExecutor):
        def __init__(self, max_workers: int, **kwargs: object) -> None:
            pools.append(max_workers)
            super().__init__(max_workers, **kwargs)

    monkeypatch.setattr("dexdash.rollout.stepping.ThreadPoolExecutor", CountingPool)
    plan = RunPlan(
        agent="expert", algo_name="expert", env_args=ENV_ARGS, horizon=5, seed=3,
        n_rollouts=4, batch_size=4,
    )  # fmt: skip
    actor = EpisodeActor("w0", cpus=cpus)
    actor.load("job", plan, None)
    handed = iter(range(4))
    finished = []
    for message in actor.run(1, "job", None):
        if isinstance(message, NeedIndex):
            actor.reply(1, next(handed, None))
        elif isinstance(message, Finished):
            finished.append(message.outcome.result.stats.index)
    actor.drop("job")
    assert sorted(finished) == [0, 1, 2, 3]
    # One thread is no pool: the rows are stepped on the episode thread. With more, the
    # episode thread steps the first block of rows and the pool the others.
    assert pools == ([] if int(cpus) == 1 else [int(cpus) - 1])


def test_viewer_frames_the_server_has_not_read_keep_only_the_newest():
    from dexdash.jobs.ray_actor import _FRAME_BUFFER, _FrameRelay

    relay = _FrameRelay()
    sent = [f"frame {k}".encode() for k in range(_FRAME_BUFFER + 40)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for datagram in sent[:10]:
            sock.sendto(datagram, relay.address)
        taken = list(wait_for(relay.take, 30, "the first frames"))
        # Read in time: every frame, in order.
        while len(taken) < 10:
            taken += relay.take()
        assert taken == sent[:10]
        # The server falls behind: the oldest go, the newest are what it reads next.
        for datagram in sent[10:]:
            sock.sendto(datagram, relay.address)
        sock.sendto(b"last", relay.address)
        wait_for(lambda: relay._buffer and relay._buffer[-1] == b"last", 30, "the last frame")
    assert list(relay.take()) == [*sent[10:], b"last"][-_FRAME_BUFFER:]
    assert relay.take() == ()
