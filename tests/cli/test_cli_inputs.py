"""Hostile and careless command-line input: each is the project's own error or a valid result."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from atpomdp.domain.params import PRESETS
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.speed import MAX_ATTEMPT_SECONDS
from tests.cli.test_cli import run

PAPER = json.loads(
    Path(__file__).parents[2].joinpath("src/atpomdp/domain/presets", PRESETS["paper"]).read_text()
)


def test_unwritable_out_is_refused_before_solving(tmp_path: Path) -> None:
    out = run(
        "solve",
        "--params",
        "paper",
        "--time-limit",
        "600",
        "--out",
        str(tmp_path / "missing" / "p.json"),
    )
    assert out.returncode == 2
    assert "cannot be written" in out.stderr and "solved" not in out.stdout
    folder = run("model", "export", "--params", "paper", "--out", str(tmp_path))
    assert folder.returncode == 2 and "is a folder" in folder.stderr


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0"])
def test_time_limit_must_be_a_finite_positive_number(tmp_path: Path, value: str) -> None:
    out = run(
        "solve", "--params", "paper", "--time-limit", value, "--out", str(tmp_path / "p.json")
    )
    assert out.returncode == 2 and "finite number above 0" in out.stderr


def test_a_missed_gap_target_is_said_and_exits_1(tmp_path: Path) -> None:
    policy = tmp_path / "paper.json"
    out = run(
        "solve", "--params", "paper", "--gap", "1e-9", "--time-limit", "1", "--out", str(policy)
    )
    assert out.returncode == 1
    assert "target missed" in out.stderr and "above --gap 1e-09" in out.stderr
    assert policy.is_file()  # the policy found is still kept


def test_npz_export_writes_exactly_the_out_file(tmp_path: Path) -> None:
    folder = tmp_path / "models"
    folder.mkdir()
    out = run("model", "export", "--params", "paper", "--format", "npz", "--out", str(folder))
    assert out.returncode == 2 and "ending in .npz" in out.stderr
    assert not (tmp_path / "models.npz").exists()


def _params_file(tmp_path: Path, **changes: object) -> Path:
    path = tmp_path / "params.json"
    path.write_text(json.dumps({**PAPER, **changes}))
    return path


def test_a_knowledge_state_that_is_not_a_name_is_refused(tmp_path: Path) -> None:
    path = _params_file(tmp_path, knowledge_states=["K 0", "K1", "K2", "K3"])
    out = run("model", "export", "--params", str(path), "--out", str(tmp_path / "m.pomdp"))
    assert out.returncode == 2 and "knowledge_states.0" in out.stderr


SEVEN_ACTIONS = {
    "actions": [*PAPER["actions"], "dance"],
    **{
        name: [*PAPER[name], PAPER[name][-1]]
        for name in (
            "action_prob_knowledge_gain_mult",
            "action_prob_engagement_gain_mult",
            "action_rewards",
            "action_speed_multipliers",
        )
    },
}


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        (SEVEN_ACTIONS, "actions"),
        (
            {"actions": ["nothing", *PAPER["actions"][1:]]},
            "actions",
        ),  # renamed: would be mapped by position
        ({"speed_obs": ["slow", "medium", "fast"]}, "speed_obs"),
        (
            {
                "knowledge_states": ["K0", "K1"],
                **{
                    name: PAPER[name][:2]
                    for name in (
                        "prob_engagement_gain",
                        "prob_engagement_loss",
                        "prob_correct_answer",
                        "prob_correct_answer_after_1_attempt",
                    )
                },
            },
            "knowledge_states",
        ),
    ],
    ids=["7 actions", "renamed action", "renamed speed", "2 knowledge levels"],
)
def test_the_tutor_refuses_params_it_cannot_use_before_solving(
    tmp_path: Path, changes: dict, field: str
) -> None:
    path = _params_file(tmp_path, **changes)
    out = run(
        "tutor",
        "--student",
        "x",
        "--db",
        str(tmp_path / "t.db"),
        "--params",
        str(path),
        "--pretest-level",
        "3",
        "--solve-time",
        "600",
        stdin="quit\n",
    )
    assert out.returncode == 2
    assert "params.json" in out.stderr and f"field '{field}'" in out.stderr


def test_terminal_tutor_survives_huge_answers_and_times(tmp_path: Path, paper_policy) -> None:
    policy = tmp_path / "paper.json"
    paper_policy.save(policy)
    db = tmp_path / "tutor.db"
    script = (
        "\n".join(
            [
                "9" * 5000,  # a 5,000-digit answer
                "3 @ " + "9" * 400,  # 400-digit seconds (a line too long)
                "3 @ " + "9" * 190,  # 190-digit seconds
                "3 @ 100000000000000000000000000000",  # 1e29 seconds
                "3 @ 1e29",
                "3 @ " + str(int(MAX_ATTEMPT_SECONDS) + 1),
                "1" * 10**6,  # a megabyte on one line
                "3 @ 12",
                "quit",
            ]
        )
        + "\n"
    )
    out = run(
        "tutor",
        "--student",
        "k",
        "--db",
        str(db),
        "--policy",
        str(policy),
        "--simulated-time",
        stdin=script,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("too long") == 3
    assert out.stdout.count("at most 3600") == 3
    assert "give the attempt's seconds as a number" in out.stdout
    store = SqlStore(make_engine(default_sqlite_url(db)))
    attempts = [
        e for e in store.events("k") if e.type in (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
    ]
    assert [a.data["seconds"] for a in attempts] == [12.0]
