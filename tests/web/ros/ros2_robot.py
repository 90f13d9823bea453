"""A ROS 2 robot for the bridge tests, run as its own process: it hears each utterance on
NS/utterance, "speaks" it for SPEAK_S seconds, then publishes NS/speech_started and
NS/speech_done. Each heard utterance is printed as a JSON line; READY is printed each time a
new bridge's topics are matched both ways (a killed bridge stays in the graph until its DDS
lease runs out, so new endpoints are told apart by their ids).

    python ros2_robot.py NAMESPACE SPEAK_S
"""

from __future__ import annotations

import json
import sys
import time

import rclpy
from std_msgs.msg import String


def main() -> None:
    namespace, speak_s = sys.argv[1], float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("test_robot")
    started = node.create_publisher(String, f"{namespace}/speech_started", 50)
    done = node.create_publisher(String, f"{namespace}/speech_done", 50)
    speaking: list[tuple[float, str]] = []  # (finish time, utterance id)

    def heard(message: String) -> None:
        utterance = json.loads(message.data)
        now = time.time()
        print(json.dumps({**utterance, "received_s": now}), flush=True)
        started.publish(String(data=utterance["id"]))
        speaking.append((now + speak_s, utterance["id"]))

    node.create_subscription(String, f"{namespace}/utterance", heard, 50)
    seen: set[bytes] = set()
    new_publisher = new_subscriber = False
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.01)
        for info in node.get_publishers_info_by_topic(f"{namespace}/utterance"):
            if bytes(info.endpoint_gid) not in seen:
                seen.add(bytes(info.endpoint_gid))
                new_publisher = True
        for info in node.get_subscriptions_info_by_topic(f"{namespace}/speech_done"):
            if bytes(info.endpoint_gid) not in seen:
                seen.add(bytes(info.endpoint_gid))
                new_subscriber = True
        if new_publisher and new_subscriber:
            new_publisher = new_subscriber = False
            time.sleep(0.5)  # let the bridge's side of the match complete too
            print("READY", flush=True)
        while speaking and speaking[0][0] <= time.time():
            done.publish(String(data=speaking.pop(0)[1]))


if __name__ == "__main__":
    main()
