"""Which runs and episodes pair, several runs compared, and a task's leaderboard."""

from __future__ import annotations

import pytest

from dexdash.policy.base import CheckpointInfo
from dexdash.stats import (
    Rate,
    Run,
    compare_jobs,
    discordant_pairs,
    fisher_exact_p_value,
    leaderboard,
    mcnemar_exact_p_value,
    runs_pair,
)

_EXPERT = CheckpointInfo(
    source="expert",
    path=None,
    algo_name="expert",
    env_metadata=None,
    obs_keys=(),
    horizon=None,
    batched=False,
)


def run(run_id: str, outcomes: list[bool], *, seed: int | None = 0, task: str = "lift_box") -> Run:
    # Episode i's seed stands in for derive_seed(seed, i): equal base seeds, equal seeds.
    base = -1 if seed is None else seed
    return Run(run_id, task, seed, {i: (base * 1000 + i, won) for i, won in enumerate(outcomes)})


def test_runs_pair_on_the_same_task_from_the_same_base_seed():
    a = run("a", [True])
    assert runs_pair(a, run("b", [False]))
    assert not runs_pair(a, run("b", [False], seed=1))
    assert not runs_pair(a, run("b", [False], task="pick_place"))
    assert not runs_pair(run("a", [True], seed=None), run("b", [True], seed=None))


def test_plans_pair_as_their_runs_will():
    from dexdash.rollout.plan import plan_run
    from dexdash.spec import EvalSpec

    def plan(**flags):
        return plan_run(
            EvalSpec(**{"agent": "expert", "env": "lift_box", "seed": 3, **flags}), _EXPERT
        )

    assert runs_pair(plan(), plan(horizon=50))
    assert not runs_pair(plan(), plan(seed=4))
    assert not runs_pair(plan(), plan(env="pick_place"))


def test_episodes_pair_by_index_and_seed():
    a = {0: (5, True), 1: (6, True), 2: (7, False), 3: (8, True)}
    b = {0: (5, False), 1: (6, True), 2: (7, True), 3: (9, False)}  # 3: another seed
    assert discordant_pairs(a, b) == (3, 1, 1)


def test_a_run_rate_is_its_verdicts_unless_the_store_counts_more():
    a = run("a", [True, False, True])
    assert a.rate == Rate(n=3, successes=2)
    counted = Run("a", "lift_box", 0, a.verdicts, completed=Rate(n=4, successes=2))
    assert counted.rate.n == 4


def test_compare_pairs_what_pairs_and_tests_the_rest_unpaired():
    a = run("a", [True] * 9 + [False])
    b = run("b", [False] * 9 + [True])
    c = run("c", [True, False], seed=7)
    result = compare_jobs([a, b, c])
    assert result.alpha_bonferroni == pytest.approx(0.05 / 3)
    ab, ac, bc = result.pairs
    assert (ab.test, ab.n_pairs, ab.discordant) == ("mcnemar_exact", 10, (9, 1))
    assert ab.p_value == mcnemar_exact_p_value(9, 1)
    assert (ac.test, ac.n_pairs) == ("fisher_exact", None)
    assert ac.p_value == fisher_exact_p_value(9, 10, 1, 2) and not ac.significant
    assert (bc.a, bc.b) == ("b", "c")
    with pytest.raises(ValueError, match="two or more"):
        compare_jobs([a])


def test_the_leaderboard_ranks_entries_linked_by_won_pairs():
    board = leaderboard(
        {
            "strong": [run("s1", [True, True, True, False])],
            "weak": [run("w1", [False, False, True, False]), run("w2", [True], seed=3)],
            "alone": [run("x1", [True, True], seed=9)],
            "empty": [run("e1", [])],
        }
    )
    labels = [e.label for e in board.entries]
    assert labels == ["strong", "weak", "alone"]  # ranked, then by pooled rate; empty left out
    strong, weak, alone = board.entries
    assert strong.strength is not None and strong.strength.rank == 1
    assert alone.strength is None
    # 1 of 1 has the higher lower bound (0.21) than 1 of 4 (0.05)
    assert weak.best_job == "w2" and weak.pooled == Rate(n=5, successes=2)
    assert board.n_pairs == 4
    (pair,) = board.comparisons
    assert (pair.a, pair.b, pair.wins_a, pair.wins_b) == ("strong", "weak", 2, 0)
