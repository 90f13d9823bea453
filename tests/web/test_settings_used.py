"""Every setting the code reads is a real field of the one settings object, and documented.

The server's code (the web app and the commands that start it) is read as Python syntax:
every ``<something>.settings.NAME`` or ``settings.NAME`` it reads must be a field or method
of :class:`Settings`, and nothing reads a setting by name with ``getattr`` (which would hide
a setting nobody can set). Every field is in the README's settings table.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from atpomdp.web.settings import Settings

SRC = Path(__file__).resolve().parents[2] / "src" / "atpomdp"
README = Path(__file__).resolve().parents[2] / "README.md"
#: Where ``settings`` is the server's Settings (elsewhere, e.g. in the engine, the same word
#: names the session's own SessionSettings).
SERVER_CODE = [
    *sorted((SRC / "web").glob("*.py")),
    SRC / "cli" / "serve.py",
    SRC / "cli" / "admin.py",
]


def _is_settings(node: ast.expr) -> bool:
    return (isinstance(node, ast.Name) and node.id == "settings") or (
        isinstance(node, ast.Attribute) and node.attr == "settings"
    )


def settings_reads(path: Path) -> tuple[set[str], list[str]]:
    """(names read as ``settings.NAME``, ``getattr`` calls on a settings object) in ``path``."""
    names: set[str] = set()
    by_name: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Attribute) and _is_settings(node.value):
            names.add(node.attr)
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "hasattr")
            and node.args
            and _is_settings(node.args[0])
        ):
            by_name.append(f"{path.name}:{node.lineno}")
    return names, by_name


def test_the_scan_finds_the_settings_the_server_reads() -> None:
    # Guards the test itself: a scan that found nothing would pass vacuously.
    names = set().union(*(settings_reads(path)[0] for path in SERVER_CODE))
    assert {"allow_demo", "max_message_bytes", "randomisation_seed", "secure_cookies"} <= names


def test_every_setting_read_is_a_field_of_the_settings_object() -> None:
    known = set(Settings.model_fields) | {
        name for name in dir(Settings) if not name.startswith("_")
    }
    unknown = {}
    for path in SERVER_CODE:
        names, by_name = settings_reads(path)
        assert by_name == [], f"settings read by name (getattr/hasattr) at {by_name}"
        if missing := names - known:
            unknown[path.name] = sorted(missing)
    assert unknown == {}, f"read but not defined by Settings: {unknown}"


def test_every_field_is_in_the_readme_table() -> None:
    documented = set(re.findall(r"`ATPOMDP_([A-Z_]+)`", README.read_text(encoding="utf-8")))
    fields = {name.upper() for name in Settings.model_fields}
    assert fields - documented == set(), "settings missing from the README's table"
    assert documented - fields - {"TEST_POSTGRES_URL"} == set(), (
        "README documents settings that do not exist"
    )


def test_tls_needs_a_certificate_and_its_key_both_readable(tmp_path: Path) -> None:
    import pytest
    from pydantic import ValidationError

    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    cert.write_text("certificate"), key.write_text("key")
    both = Settings(ssl_certfile=cert, ssl_keyfile=key)
    assert (both.ssl_certfile, both.ssl_keyfile) == (cert, key)
    assert Settings().ssl_certfile is None  # plain HTTP by default, as `make run` serves
    with pytest.raises(ValidationError, match="both"):
        Settings(ssl_certfile=cert)
    with pytest.raises(ValidationError, match="readable file"):
        Settings(ssl_certfile=cert, ssl_keyfile=tmp_path / "missing.pem")
