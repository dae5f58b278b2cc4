"""A robustness table on constructed outcomes: each level's exact McNemar test against the
control on paired episodes, Holm-corrected across the rows."""

from __future__ import annotations

import math

import pytest

from dexdash.stats.robustness import holm, robustness_table


def verdicts(outcomes: list[bool], seed0: int = 100) -> dict[int, tuple[int, bool]]:
    return {i: (seed0 + i, won) for i, won in enumerate(outcomes)}


def test_holm_steps_down_and_stays_ordered():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    assert holm([0.03, 0.02]) == pytest.approx([0.04, 0.04])
    assert holm([0.9, 0.8]) == [1.0, 1.0]
    assert holm([]) == []
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        holm([1.5])


def test_each_level_is_tested_on_its_pairs_with_the_control():
    control = verdicts([True] * 20)
    broken = verdicts([False] * 10 + [True] * 10)  # 10 pairs the control alone won
    same = verdicts([True] * 20)
    better_on_some = verdicts([True] * 19 + [False])
    table = robustness_table(
        control, [("light_scale", 0.3, same), ("friction_scale", 0.3, broken),
                  ("distractors", 3, better_on_some)],
    )  # fmt: skip
    light, friction, distractors = table.rows
    assert table.control.successes == 20 and table.control.n == 20
    assert friction.discordant == (10, 0) and friction.n_pairs == 20
    assert friction.delta == pytest.approx(-0.5)
    raw = 2 / 2**10
    assert friction.p_value_unadjusted == pytest.approx(raw)
    assert friction.p_value == pytest.approx(3 * raw)  # the smallest of three: times 3
    assert friction.differs
    assert light.p_value_unadjusted == 1.0 and light.delta == 0.0 and not light.differs
    assert distractors.p_value_unadjusted == 1.0 and distractors.delta == pytest.approx(-0.05)
    assert friction.rate.successes == 10 and math.isclose(friction.rate.success_rate, 0.5)


def test_episodes_of_other_seeds_do_not_pair():
    control = verdicts([True] * 6)
    elsewhere = verdicts([False] * 6, seed0=999)
    (row,) = robustness_table(control, [("light_scale", 2.0, elsewhere)]).rows
    assert row.n_pairs == 0 and row.delta is None and row.p_value == 1.0
    assert row.rate.n == 6  # its own rate still counts


def test_the_json_and_the_text_say_which_test_and_correction():
    control = verdicts([True, True, False, True])
    table = robustness_table(control, [("distractors", 2, verdicts([False, True, False, True]))])
    data = table.to_json()
    assert data["test"]["name"] == "mcnemar_exact" and data["test"]["correction"] == "holm"
    assert data["control"]["successes"] == 3 and data["control"]["interval"][1] <= 1.0
    assert data["rows"][0]["delta"] == pytest.approx(-0.25)
    text = table.text()
    assert "control" in text and "distractors" in text and "Holm" in text
