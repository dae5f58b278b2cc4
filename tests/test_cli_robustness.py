"""`dexdash eval --perturb` and `--robustness`: the flags, the table, the errors that list
the factors."""

from __future__ import annotations

import json

from dexdash.perturbation import FACTORS
from tests.test_cli_eval import run_main

BASE = ("--agent", "expert", "--env", "lift_box", "--horizon", "60", "--seed", "4",
        "--no_progress")  # fmt: skip


def test_robustness_prints_the_table_and_writes_its_json(capsys, tmp_path):
    out_json = tmp_path / "robustness.json"
    code, out, err = run_main(
        capsys, *BASE, "--n_rollouts", "2", "--robustness", "friction_scale=0.2,0.5",
        "distractors=1", "--json_path", str(out_json),
    )  # fmt: skip
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["factor", "level", "success"]
    assert lines[1].split()[0] == "control"
    assert [line.split()[:2] for line in lines[2:5]] == [
        ["friction_scale", "0.2"], ["friction_scale", "0.5"], ["distractors", "1"],
    ]  # fmt: skip
    assert "Holm-corrected" in lines[-1]
    data = json.loads(out_json.read_text())
    assert data["seed"] == 4 and data["control"]["n"] == 2 and len(data["rows"]) == 3


def test_perturb_is_repeatable_and_recorded(capsys, tmp_path):
    code, out, err = run_main(
        capsys, *BASE, "--n_rollouts", "1", "--perturb", "light_scale=2",
        "--perturb", "action_delay_steps=1",
    )  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["Perturb"] == {"light_scale": 2.0, "action_delay_steps": 1}


def test_bad_factors_are_errors_that_list_the_factors_and_ranges(capsys):
    for args in (
        ("--perturb", "gravity=2"),
        ("--perturb", "friction_scale=99"),
        ("--robustness", "gravity=1,2"),
        ("--robustness", "light_scale=0.5", "--perturb", "distractors=1"),
    ):
        code, out, err = run_main(capsys, *BASE, *args)
        assert code == 2 and out == "", args
        assert "dexdash eval: error: " in err
        if "gravity" in args[1] or "99" in args[1]:
            assert all(f"{name}:" in err for name in FACTORS), err
    assert "drop --perturb" in err
