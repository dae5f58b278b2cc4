"""`dexdash serve`: run the job server with uvicorn (`python server.py` does the same).

`add_serve_arguments(parser)` adds the flags, `run_serve(args)` runs them; `serve(...)` is
the same from Python. Flags left out fall back to the `DEXDASH_*` environment variables,
then to the defaults (loopback, port 8000, one worker per core but one, ./runs).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from typing import Any

from dexdash.errors import DexdashError

__all__ = ["add_serve_arguments", "main", "run_serve", "serve"]

BACKENDS = ("local", "ray")  # the choices of `Settings.backend`
# How long open connections (event streams) get to close at shutdown.
GRACEFUL_SHUTDOWN_S = 3


def serve(**options: Any) -> None:
    """Serve until SIGINT / SIGTERM, then stop taking work and shut down cleanly. `options`
    are `Settings` fields (host, port, workers, runs_dir, ...); those None or left out come
    from the `DEXDASH_*` variables, else the defaults."""
    import uvicorn
    from pydantic import ValidationError

    from dexdash.api.app import create_app
    from dexdash.api.settings import Settings

    try:
        settings = Settings(**{k: v for k, v in options.items() if v is not None})
    except ValidationError as exc:
        problems = "; ".join(
            f"--{'.'.join(map(str, e['loc'])) or 'settings'}: {e['msg']}" for e in exc.errors()
        )
        raise DexdashError(f"bad server settings: {problems}") from None
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        log_level="info",
        # Every dashboard refresh is a request: a line each would bury what matters.
        access_log=False,
    )

    class Server(uvicorn.Server):
        async def startup(self, sockets: Any = None) -> None:
            await super().startup(sockets)
            url = dashboard_url(self)
            if url is not None:  # the port bound: --port 0 (DEXDASH_PORT=0) is any free one
                print(f"dexdash: dashboard at {url} (API docs at {url}docs)", file=sys.stderr)

    # uvicorn re-raises Ctrl-C once it has shut down cleanly: no traceback for that.
    with contextlib.suppress(KeyboardInterrupt):
        Server(config).run()


def dashboard_url(server: Any) -> str | None:
    """The dashboard's URL at the first address a `uvicorn.Server` listens on (None while it
    listens on none)."""
    for listener in server.servers:
        for sock in listener.sockets:
            host, port = sock.getsockname()[:2]
            return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"
    return None


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of `dexdash serve`."""
    from dexdash.cli.args import count_type, float_at_least

    parser.add_argument("--host", help="address to listen on (default: 127.0.0.1)")
    parser.add_argument("--port", type=count_type, help="port (default: 8000)")
    parser.add_argument(
        "--workers", type=count_type, help="worker processes (default: cores - 1, at least 1)"
    )
    parser.add_argument(
        "--runs_dir", help="where the job store and every job's files live (default: ./runs)"
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        help="where episodes run: local processes (default) or Ray actors",
    )
    parser.add_argument(
        "--ray_address",
        help="with --backend ray: the Ray cluster to join (host:port, or auto: the one "
        "`ray start` started); default: a local Ray instance",
    )
    parser.add_argument(
        "--ray_resources",
        metavar="JSON",
        help="with --backend ray: what each worker actor asks of Ray, e.g. '{\"GPU\": 1}' or "
        '\'{"CPU": 2, "my_node_kind": 1}\' (default: {"CPU": 1})',
    )
    parser.add_argument(
        "--viser_port",
        type=int,
        help="port of the live 3D viewer (default: 8080, or the next free one; 0: any)",
    )
    parser.add_argument(
        "--checkpoint_dirs",
        metavar="DIR[,DIR...]",
        help="server directories a job's agent (a .pth path) or replay: dataset may lie in, "
        "besides uploads and --runs_dir (default: none)",
    )
    parser.add_argument(
        "--allow_agent_urls",
        metavar="HOST[,HOST...]",
        help="hosts an http(s):// or hf:// agent may be fetched from (* : any public host; "
        "a loopback, link-local or private address only when listed, as a host, an "
        "address or a network such as 10.0.0.0/8; default: none)",
    )
    parser.add_argument(
        "--robot_agents",
        metavar="HOST:PORT[,...]",
        help="robot agents a job may drive (HOST:* : any port on HOST; default: none)",
    )
    parser.add_argument(
        "--allow_policy_servers",
        metavar="HOST:PORT[,...]",
        help="policy servers a job's ws:// agent may name (HOST:* : any port on HOST; "
        "default: none)",
    )
    parser.add_argument(
        "--device",
        help="the local workers' torch device: auto (a GPU when there is one; the default), "
        "cpu, cuda (worker k on GPU k modulo the GPUs there are) or cuda:N",
    )
    parser.add_argument(
        "--min_free_mb",
        type=float_at_least(0, unit="MB"),
        metavar="MB",
        help="free space the runs directory keeps: below it workers stop claiming and new "
        "jobs are refused (507) until space is freed (default: 500)",
    )
    parser.add_argument(
        "--insecure",
        action="store_const",
        const=True,
        help="allow listening beyond loopback (--host) without a token (DEXDASH_TOKEN)",
    )
    parser.add_argument(
        "--private",
        action="store_const",
        const=True,
        help="every read needs the token too (the API, the event stream, files; the live "
        "viewer listens on loopback only); needs DEXDASH_TOKEN (DEXDASH_PRIVATE=1)",
    )
    parser.add_argument(
        "--log_to",
        metavar="DEST",
        nargs="+",
        action="extend",
        help="log every job, once it ends, to an experiment tracker: tensorboard:DIR, "
        "mlflow:TRACKING_URI or wandb:PROJECT (repeatable; needs dexdash[trackers]); a tracker "
        "that is down is retried and never holds up a job",
    )
    parser.add_argument(
        "--mlflow_experiment", help="with --log_to mlflow:...: the experiment (default: dexdash)"
    )
    parser.add_argument(
        "--no_viewer",
        dest="viewer",
        action="store_const",
        const=False,
        help="run without the live 3D viewer",
    )
    parser.set_defaults(run=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    serve(
        host=args.host,
        port=args.port,
        workers=args.workers,
        runs_dir=args.runs_dir,
        backend=args.backend,
        ray_address=args.ray_address,
        ray_resources=args.ray_resources,
        viser_port=args.viser_port,
        viewer=args.viewer,
        checkpoint_dirs=args.checkpoint_dirs,
        allow_agent_urls=args.allow_agent_urls,
        robot_agents=args.robot_agents,
        allow_policy_servers=args.allow_policy_servers,
        insecure=args.insecure,
        private=args.private,
        min_free_mb=args.min_free_mb,
        device=args.device,
        log_to=tuple(args.log_to) if args.log_to else None,
        mlflow_experiment=args.mlflow_experiment,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """The flags alone, without the `dexdash` CLI: exit code 2 for a DexdashError."""
    parser = argparse.ArgumentParser(prog="server.py", description="Run the dexdash server.")
    add_serve_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except DexdashError as exc:
        print(f"dexdash: error: {exc}", file=sys.stderr)
        return 2
