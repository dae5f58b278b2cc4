"""The `perturb` option (`dexdash.perturbation`): its check, the loop's factors by their
statistics, the run's record of it, and a replay of a perturbed episode."""

from __future__ import annotations

import json

import numpy as np
import pytest

import dexdash
from dexdash.contract import (
    LEFT_QUAT_SLICE,
    OBS_EEF_POS,
    OBS_OBJECT_POS,
    OBS_OBJECT_QUAT,
    RIGHT_HAND_SLICE,
    RIGHT_POS_SLICE,
    RIGHT_QUAT_SLICE,
)
from dexdash.errors import SpecError
from dexdash.io.hdf5 import DatasetReader, read_env_args
from dexdash.perturbation import (
    DEFAULT_GRID,
    FACTORS,
    check_perturb,
    loop_transforms,
    parse_levels,
)
from dexdash.spec import EvalSpec
from dexdash.transforms import ActionDelay, ActionNoise, ObservationNoise


def test_the_option_takes_name_value_pairs_a_mapping_or_json():
    assert check_perturb("--perturb", ["friction_scale=0.5", "distractors=2"]) == {
        "friction_scale": 0.5,
        "distractors": 2,
    }
    assert check_perturb("--perturb", '{"light_scale": 2}') == {"light_scale": 2.0}
    per_key = check_perturb("--perturb", ['obs_noise_std={"object_pos": 0.02}'])
    assert per_key == {"obs_noise_std": {"object_pos": 0.02}}
    assert EvalSpec(agent="expert", perturb={"distractors": 1.0}).perturb == {"distractors": 1}


@pytest.mark.parametrize(
    ("value", "says"),
    [
        (["gravity=2"], "unknown factor 'gravity'"),
        (["friction_scale=0"], r"friction_scale must be a number in \[0.1, 5\]"),
        (["distractors=1.5"], r"distractors must be an integer in \[0, 8\]"),
        (["light_scale"], "takes NAME=VALUE"),
        (["light_scale=bright"], "is not a number"),
        (['obs_noise_std={"object_quat": 0.1}'], "noisy obs keys"),
    ],
)
def test_a_bad_factor_says_what_is_allowed_and_lists_the_factors(value, says):
    with pytest.raises(SpecError, match=says) as raised:
        EvalSpec(agent="expert", perturb=value)
    if "unknown" in says or "NAME=VALUE" in says:
        for name in FACTORS:
            assert name in str(raised.value)


def test_levels_of_a_robustness_grid_are_checked():
    assert parse_levels("--robustness", ["light_scale=0.5,2", "distractors=3"]) == {
        "light_scale": (0.5, 2.0),
        "distractors": (3,),
    }
    assert parse_levels("--robustness", ["default"]) == DEFAULT_GRID
    assert set(DEFAULT_GRID) == set(FACTORS)
    for name, levels in DEFAULT_GRID.items():
        for level in levels:
            FACTORS[name].check(level)
    with pytest.raises(SpecError, match="given twice"):
        parse_levels("--robustness", ["light_scale=0.5,0.5"])


def test_the_loop_factors_are_plan_transforms():
    assert loop_transforms({"friction_scale": 0.5, "action_delay_steps": 0}) == ()
    assert loop_transforms(
        {"obs_noise_std": {"object_pos": 0.1}, "action_noise_std": 0.2, "action_delay_steps": 3}
    ) == (
        ObservationNoise(std=0.1, keys=("object_pos",)),
        ActionNoise(std=0.2),
        ActionDelay(steps=3),
    )


def test_action_noise_has_its_standard_deviation_on_positions_and_joints_only():
    rng = np.random.default_rng(0)
    noise = ActionNoise(std=0.05)
    action = np.linspace(0.0, 1.0, 46)
    draws = np.stack([noise.action(action, rng) for _ in range(4000)]) - action
    for part in (RIGHT_POS_SLICE, RIGHT_HAND_SLICE):
        assert abs(draws[:, part].mean()) < 0.003
        assert draws[:, part].std() == pytest.approx(0.05, rel=0.05)
    assert not draws[:, RIGHT_QUAT_SLICE].any() and not draws[:, LEFT_QUAT_SLICE].any()


def test_observation_noise_has_its_standard_deviation_on_its_keys_only():
    rng = np.random.default_rng(1)
    noise = ObservationNoise(std=0.02, keys=(OBS_OBJECT_POS,))
    obs = {OBS_OBJECT_POS: np.ones(3), OBS_EEF_POS: np.zeros(6), OBS_OBJECT_QUAT: np.ones(4)}
    draws = np.stack([noise.observation(obs, rng)[OBS_OBJECT_POS] for _ in range(4000)]) - 1.0
    assert draws.std() == pytest.approx(0.02, rel=0.05) and abs(draws.mean()) < 0.002
    same = noise.observation(obs, rng)
    assert same[OBS_EEF_POS] is obs[OBS_EEF_POS] and same[OBS_OBJECT_QUAT] is obs[OBS_OBJECT_QUAT]


def test_action_delay_gives_the_action_of_k_steps_before_each_episode_afresh():
    delay = ActionDelay(steps=2)
    rng = np.random.default_rng(0)
    line = delay.for_episode()
    given = [line.action(np.full(46, float(t)), rng)[0] for t in range(6)]
    assert given == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]
    assert delay.for_episode().action(np.full(46, 9.0), rng)[0] == 9.0
    assert ActionDelay(steps=0).for_episode() == ActionDelay(steps=0)


def run(tmp_path, name, agent="expert", **kwargs):
    return dexdash.evaluate(
        agent, env="lift_box", n_rollouts=2, seed=3, horizon=60, progress=False,
        json_path=tmp_path / f"{name}.json", dataset_path=tmp_path / f"{name}.hdf5", **kwargs,
    )  # fmt: skip


def test_a_perturbed_run_records_its_factors_and_its_replay_reproduces_it(tmp_path):
    perturb = {"object_mass_scale": 2.0, "distractors": 2, "action_noise_std": 0.01}
    first = run(tmp_path, "perturbed", perturb=perturb)
    assert first.plan.perturb == perturb
    assert first.stats["Perturb"] == perturb
    assert json.loads((tmp_path / "perturbed.json").read_text())["Perturb"] == perturb
    env_args = read_env_args(tmp_path / "perturbed.hdf5")
    assert env_args["env_kwargs"]["perturb"] == perturb
    again = run(tmp_path, "replayed", f"replay:{tmp_path / 'perturbed.hdf5'}")
    with (
        DatasetReader(tmp_path / "perturbed.hdf5") as a,
        DatasetReader(tmp_path / "replayed.hdf5") as b,
    ):
        for name in a.demo_names:
            x, y = a.episode(name, obs_keys=[]), b.episode(name, obs_keys=[])
            np.testing.assert_array_equal(x.actions, y.actions)
            np.testing.assert_array_equal(x.states, y.states)
    assert [e.success for e in again.episodes] == [e.success for e in first.episodes]
    plain = run(tmp_path, "plain")
    assert "Perturb" not in plain.stats
    # The same seeds: the first states differ only by the distractors the perturbed env has.
    with (
        DatasetReader(tmp_path / "plain.hdf5") as p,
        DatasetReader(tmp_path / "perturbed.hdf5") as q,
    ):
        x, y = p.episode("demo_0", obs_keys=[]), q.episode("demo_0", obs_keys=[])
        assert not np.array_equal(x.actions, y.actions)


def test_a_real_robot_takes_no_perturbation():
    with pytest.raises(SpecError, match="real robot"):
        dexdash.evaluate(
            "expert", env="lift_box", n_rollouts=1, env_kwargs={"real": True},
            perturb={"light_scale": 2.0}, progress=False,
        )  # fmt: skip


def test_the_factor_reference_lists_every_factor_with_its_range_and_the_default_grid():
    from pathlib import Path

    page = (Path(__file__).parents[2] / "docs" / "how-to" / "robustness.md").read_text()
    for factor in FACTORS.values():
        rows = [line for line in page.splitlines() if line.startswith(f"| `{factor.name}` | ")]
        row = next(line for line in rows if " to " in line)
        assert f"{factor.low:g} to {factor.high:g}" in row, row
        assert f"| {factor.where} |" in row, row
    for name, levels in DEFAULT_GRID.items():
        assert f"| `{name}` | {', '.join(f'{v:g}' for v in levels)} |" in page, name
