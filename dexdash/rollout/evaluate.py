"""`evaluate(agent, ...) -> EvalResult`: what robomimic's `run_trained_agent.py` does.

Load the agent, rebuild its env from the checkpoint's `env_metadata` (`env` overrides the
name, `env_kwargs` the kwargs), check the policy's observation keys against the env, then
run `n_rollouts` episodes (episode `i` seeded with `derive_seed(seed, i)`) in `workers`
processes (this one and `workers - 1` spawned ones, `dexdash.jobs.eval_pool`), each
stepping `batch_size` episodes in lockstep with one policy call per step for all of them
(`dexdash.rollout.episode`; the run is `dexdash.rollout.evaluation`), and write what was asked for:

- `video_path`: one MP4 of every episode in index order; `per_episode_video`: one per
  episode (`episode_{i:04d}.mp4`);
- `dataset_path`: a robomimic HDF5 file, `demo_i` for episode `i` written in index order
  whatever order the episodes finish in, flushed after each one (an interrupted run keeps
  what finished); real-robot episodes too, with the operator's label;
- `json_path`: the aggregated stats; `error_path`: the traceback if the run fails (the
  exception is raised again);
- `log_to`: the run, logged to each experiment tracker (`dexdash.trackers`) once it ends.

With `hz`, no episode is run: the policy's action rate is measured and compared with it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.errors import SpecError
from dexdash.options.keywords import evaluate_defaults, options_doc
from dexdash.rollout.eval_result import EvalResult, EvalTiming
from dexdash.rollout.evaluation import _Evaluation
from dexdash.rollout.operator import Operator
from dexdash.rollout.outputs import write_traceback
from dexdash.spec import EvalSpec

if TYPE_CHECKING:
    pass

__all__ = ["EvalResult", "EvalTiming", "evaluate", "evaluate_spec"]


def evaluate(
    agent: str | os.PathLike,
    *,
    operator: Operator | None = None,
    progress: bool = True,
    **options: Any,
) -> EvalResult:
    """Evaluate `agent` with the options of `dexdash eval`: each keyword is a field of
    `dexdash.spec.EvalSpec`, with the meaning and checks of its `--flag` (listed below).

    `seed` defaults to 0 here, so a notebook call is reproducible; robomimic's (and the
    CLI's) default is None, for which a fresh base seed is drawn and reported in
    `EvalResult.seed`. `operator` answers the prompts of real-robot episodes
    (`env_kwargs={"real": True}`, or `robot="HOST:PORT"` for a robot agent); `progress`
    shows a tqdm bar. Every option is checked before anything runs.

    Args:
        agent: What to evaluate: a robomimic or DexCap checkpoint path, a bundled demo
            (`"demo"`, `"demo_vision"`, `"demo_packaging"`), `"expert"`,
            `"replay:<file.hdf5>"`, an `https://` or `hf://` URL, or a `ws://` / `wss://`
            policy server.
        operator: Answers the prompts of real-robot episodes (`StdinOperator`,
            `ScriptedOperator`); needed for those, unused in simulation.
        progress: Show a progress bar.
        **options: The run's options by field name (`n_rollouts=10`, `video_path="x.mp4"`,
            `env_kwargs={"real": True}` or its JSON text, `early_stop=0.8`, ...): every
            field of `EvalSpec` but `agent`, each listed with its help under "Options"
            (`help(dexdash.evaluate)`) and in the options table of the Python API page.

    Returns:
        The averaged stats (robomimic's keys, `Success_Rate_CI95`, latency), the
        per-episode rows, the run plan and the paths written.

    Raises:
        TypeError: A keyword that is no option (the message lists the options).
        SpecError: An option is invalid or conflicts with another (the message names the
            flag and what is allowed); raised before any episode runs.
        CheckpointError: The agent cannot be loaded safely, or does not fit the env (missing
            keys, unsupported `algo_name`, observation keys the env lacks).
        PolicyServerUnavailable: A `ws://` policy server stays away or refuses the token.
        OperatorAbort: The operator refused a real-robot run's env mismatch.
        DexdashError: A real-robot run without an `operator`.

    Example:
        ```python
        import dexdash

        result = dexdash.evaluate(agent="demo", n_rollouts=10, seed=0, video_path="demo.mp4")
        print(result.stats["Success_Rate"], result.stats["Success_Rate_CI95"])
        ```
    """
    unknown = sorted(set(options) - set(EVALUATE_DEFAULTS))
    if unknown:
        raise TypeError(
            f"evaluate() got unknown option(s) {', '.join(unknown)}; the options are "
            f"{', '.join(EVALUATE_DEFAULTS)} (and operator, progress)"
        )
    # EvalSpec checks and converts each option (paths, JSON text): the raw values go in.
    values: dict[str, Any] = {"agent": agent, **EVALUATE_DEFAULTS, **options}
    try:
        spec = EvalSpec(**values)
    except SpecError:
        error_path = values["error_path"]
        if isinstance(error_path, str | os.PathLike) and os.fspath(error_path):
            write_traceback(Path(error_path))
        raise
    return evaluate_spec(spec, operator=operator, progress=progress)


# `evaluate`'s options: every field of EvalSpec but the agent, with its default there.
EVALUATE_DEFAULTS = evaluate_defaults(EvalSpec)
evaluate.__doc__ = f"{evaluate.__doc__}{options_doc(EvalSpec)}"


def evaluate_spec(
    spec: EvalSpec,
    *,
    operator: Operator | None = None,
    make_operator: Callable[[], Operator] | None = None,
    progress: bool = True,
) -> EvalResult:
    """`evaluate` for a built `EvalSpec` (what `dexdash eval` calls).

    `make_operator` builds the operator only if the env turns out to be a real robot (and
    no `operator` was given): the CLI's terminal operator fails without a terminal, which
    must not stop simulated runs.
    """
    try:
        result = _Evaluation(
            spec, operator=operator, make_operator=make_operator, progress=progress
        ).run()
        if spec.log_to and result.episodes:
            from dexdash.trackers.publish import log_run
            from dexdash.trackers.record import record_of_result
            from dexdash.trackers.tracker import TrackerSettings

            log_run(record_of_result(result), spec.log_to, TrackerSettings.of(spec))
        return result
    except (Exception, KeyboardInterrupt):
        if spec.error_path is not None:
            write_traceback(spec.error_path)
        raise
