"""`dexdash serve-policy --agent X --port P`: an agent served over openpi's websocket
protocol (`dexdash.serving.policy_server`), for `dexdash eval --agent ws://HOST:P` and any
openpi client."""

from __future__ import annotations

import argparse
import os
import sys
import threading

from dexdash.cli.args import int_at_least

__all__ = ["add_serve_policy_arguments", "run_serve_policy"]


def run_serve_policy(args: argparse.Namespace) -> int:
    from dexdash.options.values import parse_device
    from dexdash.serving.policy_server import (
        PolicyServer,
        ServerOptions,
        describe,
        load_served_agent,
    )

    options = ServerOptions(
        host=args.host,
        port=args.port,
        token=args.token or os.environ.get("DEXDASH_POLICY_TOKEN") or None,
        insecure=args.insecure,
        max_clients=args.max_clients,
        batch_wait_s=args.batch_wait_ms / 1000.0,
    )
    policy, info = load_served_agent(
        args.agent, device=parse_device(args.device), dp_eval_steps=args.dp_eval_steps
    )
    server = PolicyServer(policy, info, options).start()
    print(describe(server), file=sys.stderr, flush=True)  # the port is known once it listens
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        sizes = server.batcher.batch_sizes
        mean = sum(sizes) / len(sizes) if sizes else 0.0
        print(
            f"dexdash serve-policy: {sum(sizes)} requests in {len(sizes)} policy calls "
            f"(mean batch {mean:.2f})",
            file=sys.stderr,
            flush=True,
        )
    return 0


def add_serve_policy_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--agent", required=True, help="the checkpoint to serve (opened safely)")
    sp.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1)")
    sp.add_argument("--port", type=int_at_least(0), default=8765, help="port (default: 8765)")
    sp.add_argument(
        "--token",
        help="clients must send it (openpi's Authorization: Api-Key; default: "
        "$DEXDASH_POLICY_TOKEN, else none)",
    )
    sp.add_argument(
        "--insecure",
        action="store_true",
        help="allow listening beyond loopback (--host) without a token",
    )
    sp.add_argument(
        "--max_clients",
        type=int_at_least(1),
        default=64,
        help="connections served at once, one episode each (default: 64)",
    )
    sp.add_argument(
        "--batch_wait_ms",
        type=float,
        default=2.0,
        help="how long a request waits for other clients' to share its forward (default: 2)",
    )
    sp.add_argument("--device", help="torch device: auto (default), cpu, cuda or cuda:N")
    sp.add_argument(
        "--dp_eval_steps", type=int_at_least(1), help="diffusion policy: denoising steps"
    )
