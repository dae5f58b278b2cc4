"""`dexdash report`: a run as one self-contained HTML page (`dexdash.report`), from the
JSON of `dexdash eval --json_path` (a run's, a sweep's or a robustness run's), or from a
server's job, sweep or robustness run."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_report_arguments", "run_report"]


def add_report_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "source",
        nargs="?",
        help="the JSON of a `dexdash eval --json_path` run, sweep or robustness run (or, "
        "with --server, nothing)",
    )
    parser.add_argument("--out", required=True, metavar="HTML", help="the page to write")
    parser.add_argument(
        "--videos",
        metavar="DIR",
        help="with a stats JSON: the run's --per_episode_video directory (poster frames "
        "linked to the videos)",
    )
    parser.add_argument("--server", metavar="URL", help="a dexdash server (token: $DEXDASH_TOKEN)")
    whose = parser.add_mutually_exclusive_group()
    whose.add_argument("--job", metavar="ID", help="with --server: the job's report")
    whose.add_argument("--sweep", metavar="ID", help="with --server: the sweep's report")
    whose.add_argument(
        "--robustness", metavar="ID", help="with --server: the robustness run's report"
    )


def run_report(args: argparse.Namespace) -> int:
    from dexdash.report.page import report_page
    from dexdash.report.sources import record_of_json

    out = Path(args.out)
    if args.server is not None:
        which = [
            (kind, value)
            for kind, value in (
                ("jobs", args.job),
                ("sweeps", args.sweep),
                ("robustness", args.robustness),
            )
            if value
        ]
        if args.source is not None or not which:
            args.parser.error(
                "--server takes --job ID, --sweep ID or --robustness ID, and no SOURCE file"
            )
        from dexdash.server_client import ServerClient

        kind, value = which[0]
        with ServerClient(args.server) as client:
            page = client.get_text(f"/api/{kind}/{value}/report")
    else:
        if args.source is None:
            args.parser.error(
                "give an eval JSON file, or --server URL with --job, --sweep or --robustness"
            )
        source = Path(args.source)
        videos = None if args.videos is None else Path(args.videos)
        page = report_page(record_of_json(source, videos=videos), title=f"dexdash {source.stem}")
    out.write_text(page)
    print(f"dexdash: wrote {out} ({len(page.encode()) // 1024} KiB)", file=sys.stderr)
    return 0
