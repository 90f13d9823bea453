"""``atpomdp robot``: attach a physical robot to a child's session over ROS."""

from __future__ import annotations

import asyncio
import logging
import shlex

import typer

app = typer.Typer(
    help="Attach a physical robot to a child's session over ROS 2 or ROS 1.", no_args_is_help=True
)

SERVER_HELP = "The tutor's address, e.g. http://127.0.0.1:8000 (or ws://, https://, wss://)."
KEY_HELP = (
    "The session's robot key (the tablet's 'Show the robot on another screen' link, or /robot "
    "with the join code)."
)


@app.command("ros2")
def ros2(
    server: str = typer.Option(..., "--server", help=SERVER_HELP),
    key: str = typer.Option(..., "--key", help=KEY_HELP),
    namespace: str = typer.Option("/tutor", "--namespace", help="Prefix of the bridge's topics."),
    robot_name: str = typer.Option(
        "ros2-robot", "--robot-name", help="The name logged when the robot attaches."
    ),
    estimate_ms_per_char: float = typer.Option(
        0.0,
        "--estimate-ms-per-char",
        min=0.0,
        help="Report each utterance spoken after this many ms per character, for a TTS driver "
        "that publishes nothing when done (0: wait for NS/speech_done).",
    ),
    ros_args: str = typer.Option(
        "", "--ros-args", help='ROS arguments for the node, e.g. "-r /tutor/speech:=/speech".'
    ),
) -> None:
    """Run a ROS 2 node that publishes the session's utterances and relays the robot's reports."""
    from atpomdp.robot.channel import channel_url

    try:
        from atpomdp.robot.ros2 import Ros2Bridge

        bridge = Ros2Bridge(
            url=channel_url(server, key),
            robot_name=robot_name,
            namespace=namespace,
            ros_args=["--ros-args", *shlex.split(ros_args)] if ros_args else [],
            estimate_ms_per_char=estimate_ms_per_char,
        )
    except ImportError as exc:
        raise typer.BadParameter(
            f"ROS 2 is not installed here ({exc}); install it with: pip install 'atpomdp[ros]'"
        ) from None
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--server") from None
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    typer.echo(
        f"ROS 2 bridge: {namespace}/speech, /utterance, /help_action, /session <- {server}",
        err=True,
    )
    try:
        asyncio.run(bridge.run())
    except KeyboardInterrupt:
        pass


@app.command("ros1")
def ros1(
    server: str = typer.Option(..., "--server", help=SERVER_HELP),
    key: str = typer.Option(..., "--key", help=KEY_HELP),
    robot_name: str = typer.Option(
        "nao-ros1", "--robot-name", help="The name logged when the robot attaches."
    ),
    system_python: str = typer.Option(
        "/usr/bin/python3",
        "--system-python",
        help="The Python 3 that has Debian's ROS 1 packages (python3-rospy, python3-genpy, "
        "ros-std-msgs).",
    ),
) -> None:
    """Speak the original system's ROS 1 graph (nao_tutoring_behaviors) for its robot controller.

    Needs a running ROS master (ROS_MASTER_URI, default http://localhost:11311)."""
    from atpomdp.robot.channel import channel_url
    from atpomdp.robot.ros1 import run_ros1

    try:
        url = channel_url(server, key)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--server") from None
    try:
        run_ros1(url=url, robot_name=robot_name, system_python=system_python)
    except KeyboardInterrupt:
        pass
