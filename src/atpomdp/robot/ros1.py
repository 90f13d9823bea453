"""``atpomdp robot ros1``: the original system's ROS 1 graph, so its robot controller (the
``robot_controller`` node of ``nao_tutoring_behaviors``) drives a Nao unchanged.

The adapter plays the original *tablet* and *model* nodes. This process (the project's Python)
joins the robot channel and turns each ``say`` into the original messages, one at a time,
waiting for the controller's ``DONE`` before the next; a child process,
:mod:`atpomdp.robot.ros1_node`, run by the system's Python 3 with Debian's ROS 1 packages,
does the publishing and subscribing. The two talk over pipes (JSON lines).

How each utterance of a ``say`` becomes a message (``kind`` is the utterance's kind):

==============================  ====================================================  =====================
utterances                      message                                               the controller answers
==============================  ====================================================  =====================
greeting (session start)        ``tablet_msg`` msgType ``START``, questionType = the   ``robot_speech_msg``
                                session number                                        ``INTRO-DONE``
first question of a session     ``model_decision_msg`` nextStep ``QUESTION-FIRST``     ``DONE``
a later question                ``model_decision_msg`` ``QUESTION-NEXT`` (the robot    ``DONE`` (after
                                keeps the text), then ``tablet_msg``                  SHOWING-QUESTION)
                                ``SHOWING-QUESTION`` (it reads it)
feedback on an answer           ``tablet_msg`` ``CA`` (right) / ``IA`` (wrong, or      ``DONE``
                                not an answer)
help chosen (its first line)    ``model_decision_msg`` nextStep by help action:        ``DONE``
                                ``QUESTION-REPEAT`` (no action), ``THINKALOUD``,
                                ``SHOWHINT``, ``SHOWEXAMPLE`` (worked example),
                                ``SHOWSTRUCTURE`` (interactive tutorial),
                                ``TICTACTOE`` (the break)
further help lines              ``tablet_lesson_msg`` msgType ``EXAMPLE`` /            ``robot_lesson_msg``
                                ``TUTORIAL`` (``-DONE`` on the last line of the        ``DONE``
                                activity), questionNumOrPart = the line's number
tic-tac-toe lines               ``tablet_inactivity_msg`` ``TICTACTOE``                ``robot_inactivity_msg``
                                                                                      ``DONE``
the game's end                  ``tablet_msg`` ``TICTACTOE-WIN`` (the child won),      ``DONE``
                                ``TICTACTOE-LOSS``, ``TICTACTOE-DRAW``
goodbye                         ``tablet_msg`` ``END``                                 (nothing)
anything else                   ``tablet_msg`` ``SPEAK``                               ``DONE``
==============================  ====================================================  =====================

Fields not named are empty (``""``, ``0``); ``questionNum`` counts the session's problems
from 0 and ``otherInfo`` carries the ids of the utterances a message says as JSON. After each answer
(or after
``done_timeout_s`` without one) the utterances it covered are reported spoken.
"""  # noqa: E501 (the tables above are wider than a line)

from __future__ import annotations

import asyncio
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from atpomdp.robot.channel import RobotChannel

log = logging.getLogger(__name__)
NODE_SCRIPT = Path(__file__).with_name("ros1_node.py")
DONE_WORDS = frozenset({"DONE", "INTRO-DONE"})
NEXT_STEP = {
    "no-action": "QUESTION-REPEAT",
    "think-aloud": "THINKALOUD",
    "hint": "SHOWHINT",
    "worked-example": "SHOWEXAMPLE",
    "interactive-tutorial": "SHOWSTRUCTURE",
    "break": "TICTACTOE",
}
LESSON_TYPE = {"worked-example": "EXAMPLE", "interactive-tutorial": "TUTORIAL"}
GAME_END = {"child": "TICTACTOE-WIN", "robot": "TICTACTOE-LOSS", "draw": "TICTACTOE-DRAW"}
#: The robot topic each published topic's handshake comes back on (None: no answer expected).
ANSWER_TOPIC = {
    "tablet_msg": "robot_speech_msg",
    "model_decision_msg": "robot_speech_msg",
    "tablet_lesson_msg": "robot_lesson_msg",
    "tablet_inactivity_msg": "robot_inactivity_msg",
}


@dataclass
class GraphMessage:
    """One message of the original graph and the utterances it says."""

    topic: str
    fields: dict[str, Any]
    utterance_ids: list[str]
    answered: bool = True  # whether the controller sends DONE for it


def tablet(
    msg_type: str, speech: str = "", number: int = 0, question_type: str = "", other: str = ""
) -> dict[str, Any]:
    return {
        "msgType": msg_type,
        "questionNumOrPart": number,
        "questionType": question_type,
        "robotSpeech": speech,
        "otherInfo": other,
    }


def control(
    next_step: str, speech: str = "", number: int = 0, level: int = 0, other: str = ""
) -> dict[str, Any]:
    return {
        "nextStep": next_step,
        "questionNum": number,
        "questionLevel": level,
        "questionType": "",
        "robotSpeech": speech,
        "otherInfo": other,
    }


class Translator:
    """Turns the robot channel's messages into the original graph's steps (pure: no I/O)."""

    def __init__(self) -> None:
        self.session_number = 0
        self.question_number = -1  # problems shown in this session, less one
        self.help_action: str | None = None  # the activity running (lesson or game), if any

    def state(self, message: dict[str, Any]) -> None:
        self.session_number = message["session_number"]

    def steps(self, say: dict[str, Any]) -> list[GraphMessage]:
        groups: list[tuple[str | None, list[dict[str, Any]]]] = []
        for utterance in say["utterances"]:
            kind = utterance.get("kind")
            if groups and groups[-1][0] == kind and kind not in ("help", "game"):
                groups[-1][1].append(utterance)
            else:
                groups.append((kind, [utterance]))
        out: list[GraphMessage] = []
        for index, (kind, lines) in enumerate(groups):
            ids = [u["id"] for u in lines]
            text = " ".join(u["text"] for u in lines)
            other = json.dumps({"utterance_ids": ids})
            if kind == "greeting":
                self.question_number = -1
                out.append(
                    GraphMessage(
                        "tablet_msg",
                        tablet("START", text, question_type=str(self.session_number), other=other),
                        ids,
                    )
                )
            elif kind == "question":
                self.help_action = None
                self.question_number += 1
                if self.question_number == 0:
                    out.append(
                        GraphMessage(
                            "model_decision_msg",
                            control("QUESTION-FIRST", text, self.question_number, other=other),
                            ids,
                        )
                    )
                else:
                    out.append(
                        GraphMessage(
                            "model_decision_msg",
                            control("QUESTION-NEXT", text, self.question_number),
                            [],
                            answered=False,
                        )
                    )
                    out.append(
                        GraphMessage(
                            "tablet_msg",
                            tablet("SHOWING-QUESTION", "", self.question_number, other=other),
                            ids,
                        )
                    )
            elif kind == "feedback":
                out.append(
                    GraphMessage(
                        "tablet_msg",
                        tablet(
                            "CA" if say["kind"] == "right" else "IA",
                            text,
                            self.question_number,
                            other=other,
                        ),
                        ids,
                    )
                )
            elif kind in ("help", "game"):
                out.append(
                    self._help_step(
                        say,
                        lines[0],
                        index == len(groups) - 1 or groups[index + 1][0] != kind,
                        groups,
                        index,
                    )
                )
            elif kind == "goodbye":
                out.append(
                    GraphMessage(
                        "tablet_msg", tablet("END", text, other=other), ids, answered=False
                    )
                )
            else:
                out.append(GraphMessage("tablet_msg", tablet("SPEAK", text, other=other), ids))
        if (
            say["kind"] == "wrong"
            and say["help_action"] == "no-action"
            and not any(k in ("help", "game") for k, _ in groups)
        ):
            # Another try with no help: the model's decision, with nothing to say.
            position = next(
                (i + 1 for i, step in enumerate(out) if step.fields.get("msgType") == "IA"),
                len(out),
            )
            out.insert(
                position,
                GraphMessage(
                    "model_decision_msg",
                    control("QUESTION-REPEAT", "", self.question_number),
                    [],
                    answered=False,
                ),
            )
        return out

    def _help_step(
        self,
        say: dict[str, Any],
        utterance: dict[str, Any],
        last_of_kind: bool,
        groups: Any,
        index: int,
    ) -> GraphMessage:
        ids = [utterance["id"]]
        other = json.dumps({"utterance_ids": ids})
        text = utterance["text"]
        opening = say["kind"] == "wrong" and (
            index == 0 or groups[index - 1][0] not in ("help", "game")
        )
        if opening:  # the help the model chose: its first line goes with the decision
            self.help_action = say["help_action"]
            return GraphMessage(
                "model_decision_msg",
                control(
                    NEXT_STEP.get(str(say["help_action"]), "QUESTION-REPEAT"),
                    text,
                    self.question_number,
                    other=other,
                ),
                ids,
            )
        activity = self.help_action
        if activity == "break" or utterance.get("kind") == "game":
            if say.get("game_result") and last_of_kind:
                return GraphMessage(
                    "tablet_msg",
                    tablet(GAME_END[say["game_result"]], text, self.question_number, other=other),
                    ids,
                )
            return GraphMessage(
                "tablet_inactivity_msg",
                tablet("TICTACTOE", text, self.question_number, other=other),
                ids,
            )
        lesson = LESSON_TYPE.get(str(activity), "LESSON")
        finished = last_of_kind and index + 1 < len(groups) and groups[index + 1][0] == "question"
        part = int(utterance["id"].split(".")[1])
        return GraphMessage(
            "tablet_lesson_msg",
            tablet(lesson + ("-DONE" if finished else ""), text, part, other=other),
            ids,
        )


class Ros1Adapter:
    """The channel, the translator and the ROS 1 node process."""

    def __init__(
        self, *, url: str, robot_name: str, system_python: str, done_timeout_s: float = 30.0
    ) -> None:
        self.channel = RobotChannel(url, robot_name, self._on_server)
        self.system_python = system_python
        self.done_timeout_s = done_timeout_s
        self.translator = Translator()
        self._says: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._answers: asyncio.Queue[tuple[str, str]] = asyncio.Queue()
        self._node: asyncio.subprocess.Process | None = None
        self.md5: dict[str, str] = {}

    async def run(self) -> None:
        self._node = await asyncio.create_subprocess_exec(
            self.system_python,
            str(NODE_SCRIPT),
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
        )
        assert self._node.stdout is not None
        ready = json.loads(await self._node.stdout.readline() or b"{}")
        if not ready.get("ready"):
            raise RuntimeError(
                f"The ROS 1 node ({self.system_python} {NODE_SCRIPT}) did not start; is Debian's "
                "python3-rospy installed?"
            )
        self.md5 = ready["md5"]
        tasks = [
            asyncio.create_task(self._read_node()),
            asyncio.create_task(self._speak()),
            asyncio.create_task(self.channel.run_forever()),
        ]
        try:
            await asyncio.gather(*tasks)
        finally:
            for task in tasks:
                task.cancel()
            if self._node.returncode is None:
                self._node.kill()

    async def _on_server(self, message: dict[str, Any]) -> None:
        if message["type"] == "state":
            self.translator.state(message)
        elif message["type"] == "say":
            while not self._says.empty():  # what is left of an older say: the server went on
                self._says.get_nowait()
            self._says.put_nowait(message)

    async def _read_node(self) -> None:
        assert self._node is not None and self._node.stdout is not None
        while line := await self._node.stdout.readline():
            answer = json.loads(line)
            if answer.get("data") in DONE_WORDS:
                self._answers.put_nowait((answer["topic"], answer["data"]))
        raise RuntimeError("The ROS 1 node exited.")

    async def _speak(self) -> None:
        while True:
            say = await self._says.get()
            await asyncio.sleep(
                0.05
            )  # the state of the same seq (the session number) follows the say
            for step in self.translator.steps(say):
                await self._send(step)

    async def _send(self, step: GraphMessage) -> None:
        assert self._node is not None and self._node.stdin is not None
        while not self._answers.empty():
            self._answers.get_nowait()
        for utterance_id in step.utterance_ids:
            await self.channel.report("speech_started", utterance_id)
        self._node.stdin.write(
            (json.dumps({"topic": step.topic, "fields": step.fields}) + "\n").encode()
        )
        await self._node.stdin.drain()
        if step.answered:
            expected = ANSWER_TOPIC[step.topic]
            try:
                async with asyncio.timeout(self.done_timeout_s):
                    while (await self._answers.get())[0] != expected:
                        pass
            except TimeoutError:
                log.warning(
                    "no DONE on %s within %.0f s for %s", expected, self.done_timeout_s, step.fields
                )
        for utterance_id in step.utterance_ids:
            await self.channel.report("speech_done", utterance_id)


def run_ros1(*, url: str, robot_name: str, system_python: str = "/usr/bin/python3") -> None:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    asyncio.run(Ros1Adapter(url=url, robot_name=robot_name, system_python=system_python).run())
