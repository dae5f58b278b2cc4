"""`dexdash collect` (scripted expert demos to HDF5) and `dexdash train` (a policy from a
dataset)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dexdash.cli.args import count_type, json_object, positive_float, printed_warnings, seed_type
from dexdash.contract import CAMERAS
from dexdash.policy.checkpoint.normalize import ROBOMIMIC_VERSIONS
from dexdash.policy.checkpoint.robomimic_form import DEFAULT_VERSION

__all__ = ["TRAIN_ALGOS", "add_data_parsers"]

TRAIN_ALGOS = ("diffusion_policy", "bc")


def _run_collect(args: argparse.Namespace) -> int:
    from dexdash.sim.collect import collect_demos

    result = collect_demos(
        task=args.task,
        n=args.n,
        seed=args.seed,
        out=args.out,
        overwrite=args.overwrite,
        camera_names=list(args.camera_names),
        camera_height=args.camera_height,
        camera_width=args.camera_width,
        pointcloud=args.pointcloud,
        pointcloud_points=args.pointcloud_points,
        pointcloud_camera=args.pointcloud_camera,
        record_obs=not args.no_obs,
        horizon=args.horizon,
        keep_failed=args.keep_failed,
    )
    print(f"{result.path}: {result.n_success}/{result.n_episodes} episodes successful")
    return 0


def _run_train(args: argparse.Namespace) -> int:
    import torch

    from dexdash.policy.train import train

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    optional = {
        k: getattr(args, k) for k in ("device", "batch_size", "checkpoint_every", "lr", "obs_keys")
    }
    with printed_warnings():
        result = train(
            dataset=args.dataset,
            algo=args.algo,
            out=args.out,
            epochs=args.epochs,
            seed=args.seed,
            config_overrides=args.config,
            robomimic_version=args.robomimic_version,
            **{k: v for k, v in optional.items() if v is not None},
        )
    print(f"final loss: {result.final_loss:.6g}")
    return 0


def add_data_parsers(commands: argparse._SubParsersAction) -> None:
    collect = commands.add_parser(
        "collect",
        help="record scripted expert demos into a robomimic HDF5 file",
        description="Record scripted expert demos into a robomimic HDF5 file.",
    )
    collect.add_argument("--task", required=True, help="task name, e.g. lift_box or pick_place")
    collect.add_argument("--n", required=True, type=count_type, help="number of episodes")
    collect.add_argument("--seed", required=True, type=seed_type, help="seed of the first episode")
    collect.add_argument("--out", required=True, type=Path, help="HDF5 file to write")
    collect.add_argument(
        "--overwrite", action="store_true", help="replace --out if it already exists"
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
    collect.set_defaults(run=_run_collect)

    train = commands.add_parser(
        "train",
        help="train a policy on a robomimic HDF5 dataset",
        description="Train a policy on a robomimic HDF5 dataset and write checkpoints.",
    )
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
    train.set_defaults(run=_run_train)
