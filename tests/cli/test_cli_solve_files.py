"""``atpomdp solve`` on model files: .pomdpx read sparsely, the size limits, bad files refused."""

from __future__ import annotations

from pathlib import Path

from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.pomdp.problems import load_problem, problem_path
from atpomdp.pomdp.solvers import ExactValueIteration
from tests.cli.test_cli import run

TIGER_X = problem_path("tiger").with_suffix(".pomdpx")


def _bounds(stdout: str) -> tuple[float, float]:
    row = next(line for line in stdout.splitlines() if line.count("│") == 6)
    lower, upper = (float(x) for x in row.split("│")[1:3])
    return lower, upper


def test_help_tells_the_file_formats_and_both_limits() -> None:
    out = run("solve", "--help")
    assert out.returncode == 0
    for words in (".pomdpx", "--max-entries", "--max-policy-entries", "file, line and field"):
        assert words in out.stdout


def test_a_pomdpx_file_solves_to_the_value_of_the_same_model_in_cassandra_form(
    tmp_path: Path,
) -> None:
    # the exact optimum of the same tiger problem, read from its .pomdp file
    b0 = load_problem("tiger").b0
    optimum = ExactValueIteration(epsilon=1e-4).solve(load_problem("tiger")).value(b0)
    for solver in ("point-based", "exact"):
        policy_file = tmp_path / f"{solver}.json"
        out = run(
            "solve",
            "--pomdp",
            str(TIGER_X),
            "--solver",
            solver,
            "--gap",
            "0.01",
            "--time-limit",
            "120",
            "--out",
            str(policy_file),
        )
        assert out.returncode == 0, out.stderr
        lower, upper = _bounds(out.stdout)
        assert lower - 1e-4 <= optimum <= upper + 1e-4 and upper - lower <= 0.01 + 1e-6
        policy = AlphaVectorPolicy.load(policy_file)
        assert policy.alphas.shape[1] == 2
        assert policy.value(b0) >= lower - 1e-6  # the printed bound is the saved policy's


def test_a_bad_pomdpx_file_is_refused_naming_file_line_and_element(tmp_path: Path) -> None:
    text = TIGER_X.read_text(encoding="latin-1")
    broken = text.replace("0.85 0.15 0.15 0.85", "0.85 0.15 0.15")
    assert broken != text
    path = tmp_path / "broken.pomdpx"
    path.write_text(broken, encoding="latin-1")
    line = 1 + broken[: broken.index("0.85 0.15 0.15")].count("\n")
    out = run("solve", "--pomdp", str(path), "--out", str(tmp_path / "p.json"))
    assert out.returncode == 2 and not (tmp_path / "p.json").exists()
    message = " ".join(out.stderr.split())
    assert f"broken.pomdpx:{line}" in message and "<ProbTable>" in message


def test_a_file_over_the_entry_limit_is_refused_with_the_option_to_raise_it(
    tmp_path: Path,
) -> None:
    out = run(
        "solve", "--pomdp", str(TIGER_X), "--max-entries", "3", "--out", str(tmp_path / "p.json")
    )
    message = " ".join(out.stderr.split())
    assert out.returncode == 2 and "tiger.pomdpx" in message
    assert "more than the reader's limit of 3" in message and "--max-entries" in message
    accepted = run(
        "solve", "--pomdp", str(TIGER_X), "--max-entries", "12", "--out", str(tmp_path / "p.json")
    )
    assert accepted.returncode == 0, accepted.stderr  # the largest table has 3 x 2 x 2 entries


def test_a_policy_over_the_policy_limit_prints_its_bounds_and_is_not_saved(
    tmp_path: Path,
) -> None:
    policy_file = tmp_path / "p.json"
    out = run(
        "solve",
        "--pomdp",
        str(TIGER_X),
        "--gap",
        "0.01",
        "--max-policy-entries",
        "3",
        "--out",
        str(policy_file),
    )
    assert out.returncode == 2 and not policy_file.exists()
    lower, upper = _bounds(out.stdout)
    assert lower <= upper
    assert "--max-policy-entries 3" in " ".join(out.stderr.split())


def test_model_export_writes_a_pomdpx_model_as_a_cassandra_file(tmp_path: Path) -> None:
    from atpomdp.pomdp.cassandra import read_pomdp
    from atpomdp.pomdp.pomdpx import read_pomdpx

    out = tmp_path / "tiger.pomdp"
    done = run("model", "export", "--pomdp", str(TIGER_X), "--out", str(out))
    assert done.returncode == 0, done.stderr
    written, source = read_pomdp(out), read_pomdpx(TIGER_X).to_tabular()
    assert written.allclose(source, atol=1e-12)
