"""`dexdash robot-agent`: serve a robot (or the simulator standing in for one)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from dexdash.cli.args import int_at_least, positive_float

if TYPE_CHECKING:
    from dexdash.robot.camera_obs import CameraRig
    from dexdash.robot.drivers import Driver

__all__ = ["add_robot_agent_arguments", "run_robot_agent"]


def _camera_names(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected camera names separated by commas; got {text!r}")
    return names


def _box(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 6:
        raise argparse.ArgumentTypeError(
            f"expected six numbers LO_X,LO_Y,LO_Z,HI_X,HI_Y,HI_Z (metres); got {text!r}"
        )
    return values


def _cameras(args: argparse.Namespace, driver: Driver) -> CameraRig:
    """The agent's camera rig from the camera flags (ValueError for a bad combination)."""
    from dexdash.robot.camera_obs import CameraRig
    from dexdash.robot.cameras import open_cameras
    from dexdash.vision.pointcloud import WorkspaceBox

    kind = args.camera_source or ("sim" if args.driver == "sim" else "none")
    workspace = None
    if args.cloud_workspace is not None:
        box = args.cloud_workspace
        workspace = WorkspaceBox(lo=box[:3], hi=box[3:])
    sources = open_cameras(
        kind,
        driver=driver,
        names=args.cameras,
        latency_s=args.camera_latency_s,
        realsense_serial=args.realsense_serial,
        extrinsics=args.camera_extrinsics,
    )
    return CameraRig(sources, workspace=workspace)


def run_robot_agent(args: argparse.Namespace) -> int:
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
    try:
        cameras = _cameras(args, driver)
    except (OSError, ValueError) as exc:
        driver.close()
        args.parser.error(str(exc))
    except BaseException:
        driver.close()
        raise
    run_agent(driver, settings, host=args.host, port=args.port, cameras=cameras)
    return 0


def add_robot_agent_arguments(agent: argparse.ArgumentParser) -> None:
    from dexdash.robot.address import DEFAULT_PORT
    from dexdash.robot.agent import DEFAULT_HEARTBEAT_TIMEOUT_S
    from dexdash.robot.cameras import CAMERA_SOURCES
    from dexdash.robot.drivers import DRIVERS
    from dexdash.robot.timing import DEFAULT_DEADLINE_PERIODS, DEFAULT_HZ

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
    cameras = agent.add_argument_group(
        "cameras", "where <camera>_image and pointcloud observations come from"
    )
    cameras.add_argument(
        "--camera_source",
        choices=CAMERA_SOURCES,
        help="sim: render the sim driver's scene; realsense: an Intel RealSense through "
        "pyrealsense2; none (default: sim for --driver sim, none otherwise)",
    )
    cameras.add_argument(
        "--cameras",
        type=_camera_names,
        metavar="NAMES",
        help="comma-separated names served: sim, which of the scene's cameras (default all); "
        "realsense, the one name the camera is served as (default agentview)",
    )
    cameras.add_argument(
        "--camera_latency_s",
        type=float,
        default=0.0,
        help="sim camera source: delay every frame after capture",
    )
    cameras.add_argument(
        "--realsense_serial", metavar="SERIAL", help="realsense: the device (default: the only one)"
    )
    cameras.add_argument(
        "--camera_extrinsics",
        metavar="JSON",
        help='realsense: {"world_T_cam": 4x4 rows (OpenCV axes, metres)} and optionally '
        '"color_size", "depth_size" ([w, h]) and "fps"',
    )
    cameras.add_argument(
        "--cloud_workspace",
        type=_box,
        metavar="LO_X,LO_Y,LO_Z,HI_X,HI_Y,HI_Z",
        help="the world box the point cloud is cropped to (default: the table top and 60 cm "
        "above it)",
    )
