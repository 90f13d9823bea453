"""The ROS 2 bridge: a node that speaks a session's robot channel on std_msgs topics.

Run it with ``atpomdp robot ros2 --server URL --key ROBOT_KEY [--namespace /tutor]`` after
``pip install 'atpomdp[ros]'`` (rclpy, std_msgs and Fast DDS as wheels; no system ROS needed).

Topics (``NS`` is ``--namespace``, ``/tutor`` by default; every type is ``std_msgs/msg/String``):

========================  =========  ===============================================================
topic                     direction  payload
========================  =========  ===============================================================
``NS/speech``             published  the text to say, one utterance at a time (remap onto a TTS topic)
``NS/gesture``            published  the gesture name of that utterance, just before it (none: not sent)
``NS/utterance``          published  JSON ``{"id", "text", "gesture", "kind", "seq", "event",
                                     "help_action", "timestamp_ms"}`` of that utterance
``NS/help_action``        published  JSON ``{"seq", "action", "value", "action_values",
                                     "alternative_action", "belief": {"knowledge", "engaged"}}``
``NS/session``            published  ``started``, ``ended`` or ``stopped``
``NS/speech_started``     subscribed an utterance id: the robot began saying it
``NS/speech_done``        subscribed an utterance id (or empty: the one being said): it has been said
``NS/gesture_done``       subscribed an utterance id: its gesture is finished
========================  =========  ===============================================================

Utterances are published one at a time: the next one when the robot reports the previous one
done, so a TTS driver never gets a queue. A new ``say`` from the server replaces what is left
of the previous one (the server has gone on without the robot). With
``estimate_ms_per_char`` > 0 the bridge itself reports each utterance done after that many
milliseconds per character (for a TTS driver that publishes nothing when it has finished).
"""  # noqa: E501 (the tables above are wider than a line)

from __future__ import annotations

import asyncio
import json
import threading
from collections import deque
from typing import Any

from atpomdp.robot.channel import RobotChannel

DEFAULT_NAMESPACE = "/tutor"
QUEUE_DEPTH = 50


def topic(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}" if namespace not in ("", "/") else f"/{name}"


def utterance_payload(say: dict[str, Any], utterance: dict[str, Any]) -> dict[str, Any]:
    """What ``NS/utterance`` carries for one utterance of a ``say`` message."""
    return {
        "id": utterance["id"],
        "text": utterance["text"],
        "gesture": utterance["gesture"],
        "kind": utterance.get("kind"),
        "seq": say["seq"],
        "event": say["event"],
        "help_action": say["help_action"],
        "timestamp_ms": say["timestamp_ms"],
    }


def decision_payload(decision: dict[str, Any]) -> dict[str, Any]:
    return {
        key: decision[key]
        for key in ("seq", "action", "value", "action_values", "alternative_action", "belief")
    }


class Ros2Bridge:
    """The node and the channel: server messages become topics, robot reports go back."""

    def __init__(
        self,
        *,
        url: str,
        robot_name: str,
        namespace: str = DEFAULT_NAMESPACE,
        ros_args: list[str] | None = None,
        estimate_ms_per_char: float = 0.0,
    ) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        self._String = String
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(args=["atpomdp-ros2-bridge", *(ros_args or [])], context=self.context)
        self.node = rclpy.create_node("atpomdp_robot_bridge", context=self.context)
        self._publishers = {
            name: self.node.create_publisher(String, topic(namespace, name), QUEUE_DEPTH)
            for name in ("speech", "gesture", "utterance", "help_action", "session")
        }
        for name in ("speech_started", "speech_done", "gesture_done"):
            self.node.create_subscription(
                String,
                topic(namespace, name),
                lambda message, kind=name: self._from_robot(kind, message.data),
                QUEUE_DEPTH,
            )
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._spinner = threading.Thread(target=self._spin, name="ros2-spin", daemon=True)
        self.channel = RobotChannel(url, robot_name, self._on_server)
        self.estimate_ms_per_char = estimate_ms_per_char
        self._queue: deque[tuple[dict[str, Any], dict[str, Any]]] = deque()
        self._current: dict[str, Any] | None = None  # the utterance being said
        self._loop: asyncio.AbstractEventLoop | None = None

    def _spin(self) -> None:
        while self.context.ok():
            self._executor.spin_once(timeout_sec=0.1)

    async def run(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._spinner.start()
        try:
            await self.channel.run_forever()
        finally:
            self.close()

    def close(self) -> None:
        if self.context.ok():
            self._executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            self._rclpy.shutdown(context=self.context)

    # --- server -> ROS ------------------------------------------------------------------------

    async def _on_server(self, message: dict[str, Any]) -> None:
        if message["type"] == "decision":
            self._publish("help_action", json.dumps(decision_payload(message)))
        elif message["type"] == "say":
            if message["event"] == "started":
                self._publish("session", "started")
            self._queue.clear()  # what is left of an older say: the server went on without it
            self._current = None
            self._queue.extend((message, u) for u in message["utterances"])
            self._next()
            if message["event"] in ("ended", "stopped"):
                self._publish("session", message["event"])

    def _next(self) -> None:
        """Publish the next utterance (the robot reports it done before the one after)."""
        if self._current is not None or not self._queue:
            return
        say, utterance = self._queue.popleft()
        self._current = utterance
        if utterance["gesture"]:
            self._publish("gesture", utterance["gesture"])
        self._publish("utterance", json.dumps(utterance_payload(say, utterance)))
        self._publish("speech", utterance["text"])
        if self.estimate_ms_per_char > 0 and self._loop is not None:
            delay = len(utterance["text"]) * self.estimate_ms_per_char / 1000.0
            self._loop.call_later(delay, self._robot_report, "speech_done", utterance["id"])

    def _publish(self, name: str, data: str) -> None:
        message = self._String()
        message.data = data
        self._publishers[name].publish(message)

    # --- ROS -> server ------------------------------------------------------------------------

    def _from_robot(self, kind: str, utterance_id: str) -> None:
        """A robot topic's callback (the spinner thread): hand it to the event loop."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._robot_report, kind, utterance_id)

    def _robot_report(self, kind: str, utterance_id: str) -> None:
        current = self._current
        if not utterance_id and current is not None:
            utterance_id = current["id"]  # a driver that only says "done"
        if not utterance_id:
            return
        asyncio.ensure_future(self.channel.report(kind, utterance_id))
        if kind == "speech_done" and current is not None and current["id"] == utterance_id:
            self._current = None
            self._next()
