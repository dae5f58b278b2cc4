"""`dexdash robot-agent`: serve a robot (or the simulator standing in for one)."""

from __future__ import annotations

import argparse

from dexdash.cli.args import int_at_least, positive_float

__all__ = ["add_robot_agent_parser"]


def _run_robot_agent(args: argparse.Namespace) -> int:
    from dexdash.robot.agent import AgentSettings, run_agent
    from dexdash.robot.drivers import make_driver
    from dexdash.robot.safety import SafetyLimits

    if args.driver == "sim":
        if args.driver_config is not None:
            args.parser.error("--driver_config is for --driver deoxys_leap")
        options = {"task": args.task, "latency_s": args.latency_s, "obs_noise": args.obs_noise}
    else:
        if args.latency_s or args.obs_noise:
            args.parser.error("--latency_s and --obs_noise are for --driver sim")
        options = {"driver_config": args.driver_config}
    try:
        limits = SafetyLimits() if args.limits is None else SafetyLimits.from_file(args.limits)
        settings = AgentSettings(
            task=args.task,
            hz=args.hz,
            deadline_s=args.deadline_s,
            heartbeat_timeout_s=args.heartbeat_timeout_s,
            limits=limits,
        )
        driver = make_driver(args.driver, **options)
    except (OSError, ValueError) as exc:
        args.parser.error(str(exc))
    run_agent(driver, settings, host=args.host, port=args.port)
    return 0


def add_robot_agent_parser(commands: argparse._SubParsersAction) -> None:
    from dexdash.robot.address import DEFAULT_PORT
    from dexdash.robot.agent import DEFAULT_HEARTBEAT_TIMEOUT_S
    from dexdash.robot.drivers import DRIVERS
    from dexdash.robot.timing import DEFAULT_DEADLINE_PERIODS, DEFAULT_HZ

    agent = commands.add_parser(
        "robot-agent",
        help="serve a robot (or the simulator standing in for one) to real-robot evaluations",
        description="Run beside the robot and own its hardware: serves `dexdash eval --robot "
        "HOST:PORT` and real-robot jobs, enforcing workspace, speed and hand limits, the "
        "control rate, action deadlines, the e-stop and the controller's heartbeat.",
    )
    agent.add_argument("--driver", required=True, choices=DRIVERS, help="the hardware driver")
    agent.add_argument("--host", default="127.0.0.1", help="address to listen on")
    agent.add_argument(
        "--port", type=int_at_least(0), default=DEFAULT_PORT, help="port (0: any free port)"
    )
    agent.add_argument(
        "--hz", type=positive_float, default=DEFAULT_HZ, help="control rate (default: 20)"
    )
    agent.add_argument("--task", default="lift_box", help="the task (the sim driver's scene)")
    agent.add_argument(
        "--deadline_s",
        type=positive_float,
        help="drop an action whose observation is older than this on arrival (default: "
        f"{DEFAULT_DEADLINE_PERIODS:g} control periods)",
    )
    agent.add_argument(
        "--heartbeat_timeout_s",
        type=positive_float,
        default=DEFAULT_HEARTBEAT_TIMEOUT_S,
        help="hold the robot when the controller is silent this long",
    )
    agent.add_argument(
        "--limits", metavar="JSON", help="safety limits file (workspace per arm, speeds)"
    )
    agent.add_argument(
        "--latency_s", type=float, default=0.0, help="sim driver: delay every observation"
    )
    agent.add_argument(
        "--obs_noise", type=float, default=0.0, help="sim driver: observation noise std"
    )
    agent.add_argument(
        "--driver_config", metavar="JSON", help="deoxys_leap driver: its wiring and gains"
    )
    agent.set_defaults(run=_run_robot_agent, parser=agent)
