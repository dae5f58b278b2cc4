"""Checkpoint sweeps: agents expanded, ordered by epoch, run on the same seeds, ranked."""

from __future__ import annotations

import json

import pytest
import torch

from dexdash.cli import main
from dexdash.errors import SpecError
from dexdash.rollout.sweep import checkpoint_epoch, expand_agents, run_sweep
from dexdash.spec import EvalSpec


def test_agents_expand_from_directories_and_globs(tmp_path):
    for name in ("model_epoch_10.pth", "model_epoch_2.pth", "notes.txt"):
        (tmp_path / name).write_text("x")
    pattern = str(tmp_path / "model_epoch_*.pth")
    assert expand_agents([str(tmp_path)]) == expand_agents([pattern])
    assert [p.rsplit("/", 1)[-1] for p in expand_agents([pattern, "expert"])] == [
        "model_epoch_10.pth", "model_epoch_2.pth", "expert"
    ]  # fmt: skip
    # Each agent once, in the order first given.
    assert expand_agents(["expert", str(tmp_path), "expert"])[0] == "expert"
    with pytest.raises(SpecError, match="no file matches the pattern"):
        expand_agents([str(tmp_path / "none_*.pth")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SpecError, match=r"holds no \.pth checkpoint"):
        expand_agents([str(tmp_path / "empty")])


def test_the_epoch_comes_from_the_checkpoint_else_its_name(tmp_path):
    from dexdash.policy.agents.files import demo_checkpoint_path

    raw = torch.load(demo_checkpoint_path(), weights_only=True)
    raw["variable_state"] = {"epoch": 7}
    torch.save(raw, tmp_path / "whatever.pth")
    assert checkpoint_epoch(str(tmp_path / "whatever.pth")) == 7
    raw.pop("variable_state")
    torch.save(raw, tmp_path / "model_epoch_30.pth")
    assert checkpoint_epoch(str(tmp_path / "model_epoch_30.pth")) == 30
    assert checkpoint_epoch("expert") is None


def test_a_sweep_ranks_agents_on_the_same_seeds(hold_dataset):
    spec = EvalSpec(agent="expert", env="lift_box", n_rollouts=4, horizon=200, seed=3)
    sweep = run_sweep(spec, [f"replay:{hold_dataset}", "expert"], progress=False)
    assert sweep.best.agent == "expert" and sweep.best.successes == 4
    assert sweep.runner_up is not None and sweep.runner_up.successes == 0
    # Every agent ran the same seeds.
    seeds = [[e.seed for e in p.result.episodes] for p in sweep.points]
    assert seeds[0] == seeds[1]
    # Four discordant pairs all one way: 2 / 2**4 = 0.125, not below 0.05.
    assert sweep.verdict.discordant == (4, 0) and sweep.verdict.p_value == pytest.approx(0.125)
    assert sweep.verdict.n_pairs == 4
    assert not sweep.verdict.distinguishable
    table = sweep.table()
    assert "expert" in table.splitlines()[2] and "<- best" in table
    assert "not distinguishable at 0.05" in table
    assert not sweep.verdict.tied and "tied" not in table
    assert json.loads(json.dumps(sweep.to_json()))["best"]["agent"] == "expert"


def test_a_tie_on_success_rate_is_said():
    from dexdash.rollout.sweep import sweep_table
    from dexdash.stats import Standing, judge

    later = Standing("model_epoch_20.pth", 20, {0: (5, False), 1: (6, True)})
    earlier = Standing("model_epoch_10.pth", 10, {0: (5, True), 1: (6, False)})
    fewer = Standing("model_epoch_30.pth", 30, {0: (5, True)})
    verdict = judge([later, earlier, fewer])
    assert verdict is not None
    # 1/1 beats 1/2 on rate; then 1/2 and 1/2 tie, and the earlier epoch is the runner-up.
    assert (verdict.best, verdict.runner_up, verdict.tied) == (fewer, earlier, False)
    tie = judge([later, earlier])
    assert tie is not None and (tie.best, tie.runner_up, tie.tied) == (earlier, later, True)
    comparison = tie.comparison()
    assert comparison is not None and comparison["tied"] is True
    assert comparison["discordant"] == [1, 1] and comparison["p_value"] == 1.0
    table = sweep_table(
        [earlier.row(), later.row()], best=earlier.row(), runner_up=later.row(),
        comparison=comparison,
    )  # fmt: skip
    assert table.splitlines()[-1] == (
        "tied on success rate: the best is the one with the higher interval bound, then the "
        "earlier epoch"
    )


def test_a_sweep_refuses_what_it_cannot_do(hold_dataset, tmp_path):
    spec = EvalSpec(agent="expert", env="lift_box", n_rollouts=2, horizon=5, seed=0)
    with pytest.raises(SpecError, match="two or more agents"):
        run_sweep(spec, ["expert"])
    with pytest.raises(SpecError, match="needs --seed"):
        run_sweep(spec.replace(seed=None), ["expert", f"replay:{hold_dataset}"])
    with pytest.raises(SpecError, match="--video_path with several agents"):
        run_sweep(
            spec.replace(video_path=str(tmp_path / "v.mp4")), ["expert", f"replay:{hold_dataset}"]
        )


def test_dexdash_eval_with_several_agents_prints_the_sweep(capsys, hold_dataset, tmp_path):
    out_json = tmp_path / "sweep.json"
    code = main([
        "eval", "--agent", "expert", f"replay:{hold_dataset}", "--env", "lift_box",
        "--n_rollouts", "2", "--horizon", "200", "--seed", "5", "--no_progress",
        "--json_path", str(out_json),
    ])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0 and "<- best" in out and "exact McNemar" in out
    data = json.loads(out_json.read_text())
    assert data["seed"] == 5 and data["agents"][0]["agent"] == "expert"
    assert data["paired_test"]["discordant"] == [2, 0]
