"""The run's options are declared once (`dexdash.spec.EvalSpec`): `dexdash eval`,
`dexdash.evaluate` and the server's job request expose the same ones, with the same defaults,
and each option a surface leaves out says why in its declaration."""

from __future__ import annotations

import argparse
import inspect
from dataclasses import MISSING

import pytest
from pydantic import ValidationError

from dexdash.api.schemas import JobCreate
from dexdash.cli import build_parser
from dexdash.options.option import Server, default_of, options_of
from dexdash.rollout.evaluate import EVALUATE_DEFAULTS, evaluate
from dexdash.spec import EvalSpec

OPTIONS = {each.name: (each, declared) for each, declared in options_of(EvalSpec)}
# What each surface has besides the run's options: how the run is driven, not what it is.
# the terminal's operator, a server, a robustness run (several runs: the command's, not one run's)
CLI_OWN = {"operator_answers", "server", "no_progress", "robustness"}
EVALUATE_OWN = {"agent", "operator", "progress"}  # `agent` is its first argument
JOB_OWN = {"video", "priority"}  # the server's video layout, the queue's order


def _eval_flags() -> dict[str, argparse.Action]:
    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser = commands.choices["eval"]
    return {a.dest: a for a in parser._actions if a.dest != "help"}


# The flags of an option's JSON keys (`--latency_ms` for `--timing`'s `latency_ms`).
KEY_FLAGS = {
    f"{name}.{key.key}" for name, (_, declared) in OPTIONS.items() for key in declared.keys
}


def test_every_option_is_a_flag_of_dexdash_eval_with_its_default():
    flags = _eval_flags()
    assert set(flags) - set(OPTIONS) - KEY_FLAGS == CLI_OWN
    for name, (each, _) in OPTIONS.items():
        action = flags[name]
        assert f"--{name}" in action.option_strings
        default = default_of(each)
        if default is MISSING:
            assert action.required, name
        elif isinstance(default, tuple):
            assert action.default == list(default), name
        elif isinstance(default, dict):  # a JSON object's flag: nothing given
            assert action.default is None, name
        else:
            assert action.default == default, name


def test_the_flags_of_an_options_keys_make_its_json_object():
    from dexdash.cli.eval_cmd import _spec_flags
    from dexdash.errors import SpecError
    from dexdash.rollout.timing import TimingModel

    parse = build_parser().parse_args
    args = parse(["eval", "--agent", "demo", "--latency_ms", "50", "--latency_jitter_ms", "5"])
    timing = _spec_flags(args)["timing"]
    assert EvalSpec(agent="demo", timing=timing).timing == TimingModel(latency_ms=50, jitter_ms=5)
    args = parse(["eval", "--agent", "demo", "--realtime"])
    assert _spec_flags(args)["timing"] == {"realtime": True}
    assert _spec_flags(parse(["eval", "--agent", "demo"]))["timing"] is None
    both = parse(["eval", "--agent", "demo", "--timing", "{}", "--latency_ms", "5"])
    with pytest.raises(SpecError, match="--timing or its flags"):
        _spec_flags(both)


def test_robomimics_flag_spellings_are_kept():
    flags = _eval_flags()
    assert "--trust-checkpoint" in flags["trust_checkpoint"].option_strings
    assert flags["agent"].nargs == "+" and flags["camera_names"].nargs == "+"


def test_every_option_is_a_keyword_of_evaluate_with_its_default():
    parameters = set(inspect.signature(evaluate).parameters) - {"options"}
    assert parameters == EVALUATE_OWN
    assert set(EVALUATE_DEFAULTS) == set(OPTIONS) - {"agent"}
    for name, default in EVALUATE_DEFAULTS.items():
        expected = 0 if name == "seed" else default_of(OPTIONS[name][0])  # seeded in notebooks
        assert default == expected, name
    for name in EVALUATE_DEFAULTS:
        assert f"    {name} (default" in evaluate.__doc__  # listed in its docstring


def test_evaluate_refuses_a_keyword_that_is_no_option():
    with pytest.raises(TypeError, match=r"unknown option.*n_rollout\b.*n_rollouts"):
        evaluate("demo", n_rollout=3)


def test_a_job_takes_the_options_a_server_takes_and_says_why_not_for_the_others():
    fields = set(JobCreate.model_fields)
    assert fields - set(OPTIONS) == JOB_OWN
    for name, (_, declared) in OPTIONS.items():
        if isinstance(declared.server, Server):
            assert name in fields, name
            continue
        assert name not in fields and len(declared.server) > 20, name
        with pytest.raises(ValidationError, match=f"{name} is not taken by the server"):
            JobCreate.model_validate({"agent": "demo", name: None})


def test_the_jobs_defaults_are_the_options_but_where_the_server_says_otherwise():
    for name, info in JobCreate.model_fields.items():
        if name in JOB_OWN:
            continue
        each, declared = OPTIONS[name]
        assert isinstance(declared.server, Server)
        default = info.get_default(call_default_factory=True)
        if name == "workers":  # a job's default: as many as are free
            assert default is None
        elif name != "agent":
            expected = default_of(each)
            assert default == (list(expected) if isinstance(expected, tuple) else expected)


def test_the_jobs_schema_publishes_the_bounds_the_options_check():
    schema = JobCreate.model_json_schema()["properties"]
    assert (schema["n_rollouts"]["minimum"], schema["n_rollouts"]["maximum"]) == (1, 10**9)
    assert schema["seed"]["minimum"] == 0 and schema["camera_height"]["minimum"] == 2
    assert schema["fps"]["exclusiveMinimum"] == 0
