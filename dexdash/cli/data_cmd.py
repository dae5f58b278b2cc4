"""`dexdash collect` (scripted expert demos to HDF5) and `dexdash train` (a policy from a
dataset)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dexdash.cli.args import (
    count_type,
    flag_values,
    json_object,
    positive_float,
    printed_warnings,
    seed_type,
)
from dexdash.contract import CAMERAS, OBJECT_SETS
from dexdash.policy.algos import SUPPORTED_ALGOS
from dexdash.policy.checkpoint.normalize import ROBOMIMIC_VERSIONS
from dexdash.policy.checkpoint.robomimic_form import DEFAULT_VERSION

__all__ = [
    "TRAIN_ALGOS",
    "add_collect_arguments",
    "add_train_arguments",
    "run_collect",
    "run_train",
]

TRAIN_ALGOS = SUPPORTED_ALGOS  # every algorithm of the registry trains


def run_collect(args: argparse.Namespace) -> int:
    from dexdash.sim.collect import collect_demos

    flags = flag_values(args, leave_out=("no_obs",))
    result = collect_demos(**flags, record_obs=not args.no_obs)
    print(f"{result.path}: {result.n_success}/{result.n_episodes} episodes successful")
    return 0


def run_train(args: argparse.Namespace) -> int:
    import torch

    from dexdash.policy.train import train

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    flags = flag_values(args, leave_out=("threads",))
    given = {name: value for name, value in flags.items() if value is not None}  # else train's
    with printed_warnings():
        result = train(**given)
    print(f"final loss: {result.final_loss:.6g}")
    return 0


def add_collect_arguments(collect: argparse.ArgumentParser) -> None:
    collect.add_argument(
        "--task", required=True, help="task name, as `dexdash.sim.task_names()` lists them"
    )
    collect.add_argument("--n", required=True, type=count_type, help="number of episodes")
    collect.add_argument("--seed", required=True, type=seed_type, help="seed of the first episode")
    collect.add_argument("--out", required=True, type=Path, help="HDF5 file to write")
    collect.add_argument(
        "--overwrite", action="store_true", help="replace --out if it already exists"
    )
    collect.add_argument(
        "--objects",
        choices=OBJECT_SETS,
        default="train",
        help="the object set of a task that has several (train)",
    )
    collect.add_argument(
        "--camera_names",
        nargs="+",
        default=[],
        metavar="CAM",
        help=f"cameras whose images are recorded as obs/<cam>_image ({', '.join(CAMERAS)}; "
        "default: none, low-dim observations only)",
    )
    collect.add_argument(
        "--camera_height", type=count_type, default=84, help="image height in pixels (84)"
    )
    collect.add_argument(
        "--camera_width", type=count_type, default=84, help="image width in pixels (84)"
    )
    collect.add_argument(
        "--pointcloud",
        action="store_true",
        help="record obs/pointcloud: the colored point cloud of the table workspace "
        "(N x 6: world xyz, rgb in [0, 1]), as DexCap's policies read it",
    )
    collect.add_argument(
        "--pointcloud_points",
        type=count_type,
        default=10000,
        help="points per cloud (10000, as DexCap's datasets; its PointNet reads 1000 of them)",
    )
    collect.add_argument(
        "--pointcloud_camera",
        choices=CAMERAS,
        default="agentview",
        help="the camera whose depth and color make the cloud (agentview)",
    )
    collect.add_argument(
        "--horizon", type=count_type, help="maximum steps per episode (default: the task's)"
    )
    collect.add_argument(
        "--keep_failed", action="store_true", help="also write episodes the expert failed"
    )
    collect.add_argument(
        "--no_obs", action="store_true", help="record only actions and states, no observations"
    )


def add_train_arguments(train: argparse.ArgumentParser) -> None:
    train.add_argument("--dataset", required=True, type=Path, help="robomimic HDF5 dataset")
    train.add_argument("--algo", required=True, choices=TRAIN_ALGOS, help="algorithm")
    train.add_argument("--out", required=True, type=Path, help="where checkpoints are written")
    train.add_argument("--epochs", required=True, type=count_type, help="training epochs")
    train.add_argument("--seed", required=True, type=seed_type, help="random seed")
    train.add_argument("--device", help="torch device, e.g. cpu or cuda:0 (default: the trainer's)")
    train.add_argument("--batch_size", type=count_type, help="batch size (default: the trainer's)")
    train.add_argument(
        "--checkpoint_every", type=count_type, metavar="K", help="save a checkpoint every K epochs"
    )
    train.add_argument("--lr", type=positive_float, help="learning rate (default: the config's)")
    train.add_argument(
        "--obs_keys",
        nargs="+",
        metavar="KEY",
        help="observations the policy reads (default: every low-dim key); <camera>_image "
        "keys are images (robomimic's VisualCore), pointcloud the colored cloud (DexCap's "
        "PointNet), e.g. --obs_keys robot0_eef_pos robot0_eef_quat agentview_image",
    )
    train.add_argument(
        "--threads",
        type=count_type,
        help="CPU threads for torch (default: torch's; 1 is much faster on a shared machine)",
    )
    train.add_argument(
        "--config",
        dest="config_overrides",
        type=json_object,
        metavar="JSON",
        help="overrides merged into the algorithm's robomimic-style default config, e.g. "
        '\'{"algo": {"unet": {"down_dims": [32, 64, 128]}}}\'',
    )
    train.add_argument(
        "--robomimic_version",
        choices=ROBOMIMIC_VERSIONS,
        default=DEFAULT_VERSION,
        help="the robomimic version whose checkpoint form is written, so that its "
        "policy_from_checkpoint loads it (default: %(default)s; diffusion_policy needs 0.5; "
        "0.3 and 0.4 have no action normalisation)",
    )
