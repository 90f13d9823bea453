"""The robot channel's client, shared by the ROS adapters.

:class:`RobotChannel` connects to ``ws(s)://HOST/robot/{key}``, attaches as the child's
physical robot, hands every server message to a callback (validated against
:data:`atpomdp.web.robot.robot_message_adapter`) and sends the robot's speech reports. It
reconnects with backoff (0.2 s doubling to 5 s) and attaches again each time, so killing and
restarting an adapter, or restarting the server, re-attaches it. A ``4404`` close (unknown key)
is final.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Awaitable, Callable
from typing import Any

import websockets
from websockets.asyncio.client import ClientConnection, connect

from atpomdp.web.robot import CLOSE_UNKNOWN_KEY, robot_message_adapter

log = logging.getLogger(__name__)

Handler = Callable[[dict[str, Any]], Awaitable[None]]


class UnknownRobotKeyError(RuntimeError):
    """The server knows no session with this robot key."""


def channel_url(server: str, key: str) -> str:
    """``http://host:port`` (or ``ws://``, ``https://``, ``wss://``) and a key -> the channel
    URL."""
    base = server.rstrip("/")
    for http, ws in (("http://", "ws://"), ("https://", "wss://")):
        if base.startswith(http):
            base = ws + base[len(http) :]
    if not base.startswith(("ws://", "wss://")):
        raise ValueError(
            f"The server URL must start with http://, https://, ws:// or wss://. Got {server!r} "
            "instead."
        )
    return f"{base}/robot/{key}"


class RobotChannel:
    """One robot's connection to a session's robot channel (see the module docstring)."""

    def __init__(self, url: str, robot_name: str, on_message: Handler) -> None:
        self.url = url
        self.robot_name = robot_name
        self._on_message = on_message
        self._socket: ClientConnection | None = None
        self.attached = asyncio.Event()

    async def run_forever(self) -> None:
        """Connect, attach and relay messages until cancelled (or the key is unknown)."""
        delay = 0.2
        while True:
            try:
                async with connect(
                    self.url, open_timeout=10, ping_interval=10, ping_timeout=10
                ) as socket:
                    self._socket = socket
                    await socket.send(json.dumps({"type": "attach", "robot": self.robot_name}))
                    delay = 0.2
                    async for frame in socket:
                        message = json.loads(frame)
                        robot_message_adapter.validate_python(message)
                        if message["type"] == "attached":
                            self.attached.set()
                        if message["type"] == "error" and message["code"] == "unknown_session":
                            raise UnknownRobotKeyError(
                                "The server knows no session with this robot key."
                            )
                        await self._on_message(message)
            except websockets.ConnectionClosed as closed:
                if closed.rcvd is not None and closed.rcvd.code == CLOSE_UNKNOWN_KEY:
                    raise UnknownRobotKeyError(
                        "The server knows no session with this robot key."
                    ) from None
                log.warning("robot channel closed (%s); reconnecting in %.1f s", closed, delay)
            except OSError as exc:
                log.warning("cannot reach the robot channel (%s); retrying in %.1f s", exc, delay)
            finally:
                self._socket = None
                self.attached.clear()
            await asyncio.sleep(delay)
            delay = min(delay * 2, 5.0)

    async def report(self, type_: str, utterance_id: str) -> None:
        """Send ``speech_started``, ``speech_done`` or ``gesture_done`` (dropped while offline:
        the server stops waiting for a robot that went away)."""
        socket = self._socket
        if socket is None:
            return
        try:
            await socket.send(json.dumps({"type": type_, "utterance_id": utterance_id}))
        except websockets.ConnectionClosed:
            pass
