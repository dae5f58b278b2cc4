"""`dexdash export`: robomimic HDF5 episodes (files, or a job of a server) as a
LeRobotDataset."""

from __future__ import annotations

import argparse
import shutil
import tarfile
import tempfile
from pathlib import Path

from dexdash.errors import DatasetError

# The formats `run_export` writes. Its writer (`dexdash.io.lerobot_export`: pyarrow, h5py)
# is imported when the command runs, not at every start of `dexdash`.
FORMATS = ("lerobot",)

__all__ = ["add_export_arguments", "export_from_server", "run_export"]


def export_from_server(
    server: str, job_id: str, out: Path, *, task: str | None = None, overwrite: bool = False
) -> Path:
    """Download job `job_id`'s LeRobot export from the server (`GET /api/jobs/{id}/export`,
    a tar) and unpack it as the folder `out`; the token comes from `$DEXDASH_TOKEN`."""
    from dexdash.server_client import ServerClient

    if out.exists() and not overwrite:
        raise DatasetError(f"{out} already exists; pass --overwrite to replace it")
    params = {"format": "lerobot", **({"task": task} if task is not None else {})}
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.", dir=out.parent) as tmp:
        archive = Path(tmp) / "export.tar"
        with ServerClient(server) as client:
            client.download_path(
                f"/api/jobs/{job_id}/export", archive, params=params, what=f"job {job_id}'s export"
            )
        with tarfile.open(archive) as tar:
            tar.extractall(tmp, filter="data")
        (root,) = (p for p in Path(tmp).iterdir() if p.is_dir())
        if out.exists():
            shutil.rmtree(out)
        root.rename(out)
    return out


def run_export(args: argparse.Namespace) -> int:
    if args.server is not None:
        if args.sources or args.job is None:
            args.parser.error("--server takes --job ID and no SOURCE files")
        export_from_server(
            args.server, args.job, args.out, task=args.task, overwrite=args.overwrite
        )
        print(f"{args.out}: job {args.job} as a LeRobotDataset")
        return 0
    if args.job is not None:
        args.parser.error("--job needs --server URL")
    if not args.sources:
        args.parser.error("give one or more SOURCE files, or --server URL --job ID")
    from dexdash.io.lerobot_export import export_lerobot

    result = export_lerobot(args.sources, args.out, task=args.task, overwrite=args.overwrite)
    print(
        f"{result.root}: {result.n_episodes} episodes, {result.n_frames} frames "
        f"({', '.join(f for f in result.features if f.startswith(('action', 'observation')))})"
    )
    return 0


def add_export_arguments(export: argparse.ArgumentParser) -> None:
    export.add_argument(
        "sources",
        nargs="*",
        type=Path,
        metavar="SOURCE",
        help="robomimic HDF5 files: collect's output, an eval's --dataset_path, a job's "
        "episodes/episode_NNNN.hdf5 (their demos, in order, make the dataset's episodes)",
    )
    export.add_argument(
        "--format", choices=FORMATS, required=True, help="the dataset format to write"
    )
    export.add_argument(
        "--out", required=True, type=Path, help="the dataset folder to write (a new one)"
    )
    export.add_argument("--server", metavar="URL", help="export a job of this dexdash server")
    export.add_argument("--job", metavar="ID", help="the job to export (with --server)")
    export.add_argument(
        "--task", help="the task string of every episode (default: the task's description)"
    )
    export.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
