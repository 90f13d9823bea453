"""Server-side login sessions, set-up tokens in their own table, disabled accounts, and facts
recorded with the study (the allocation seed).

Set-up tokens were kept as placeholder rows of the researchers table (username ``@setup:...``,
password hash ``sha256$<digest>``); they move to ``setup_tokens`` with their digests, so a
link printed before the upgrade still works.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

OLD_SETUP_PREFIX = "@setup:"
OLD_DIGEST_PREFIX = "sha256$"


def upgrade() -> None:
    with op.batch_alter_table("researchers") as batch:
        batch.add_column(sa.Column("disabled_at", sa.DateTime(timezone=True), nullable=True))
    op.create_table(
        "login_sessions",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("token_digest", sa.String(), nullable=False),
        sa.Column("researcher_id", sa.Integer(), nullable=False),
        sa.Column("csrf_token", sa.String(), nullable=False),
        sa.Column("client", sa.String(), nullable=False),
        sa.Column("user_agent", sa.String(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("last_seen_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["researcher_id"],
            ["researchers.id"],
            name="fk_login_sessions_researcher_id_researchers",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_login_sessions"),
        sa.UniqueConstraint("token_digest", name="uq_login_sessions_token_digest"),
    )
    op.create_index("ix_login_sessions_researcher_id", "login_sessions", ["researcher_id"])
    setup_tokens = op.create_table(
        "setup_tokens",
        sa.Column("token_digest", sa.String(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("token_digest", name="pk_setup_tokens"),
    )
    op.create_table(
        "study_settings",
        sa.Column("name", sa.String(), nullable=False),
        sa.Column("value", sa.Text(), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("name", name="pk_study_settings"),
    )
    researchers = sa.table(
        "researchers",
        sa.column("username", sa.String()),
        sa.column("password_hash", sa.String()),
        sa.column("created_at", sa.DateTime(timezone=True)),
    )
    placeholder = researchers.c.username.startswith(OLD_SETUP_PREFIX)
    digest = sa.func.substr(researchers.c.password_hash, len(OLD_DIGEST_PREFIX) + 1)
    moved = sa.select(digest, researchers.c.created_at).where(
        placeholder, researchers.c.password_hash.startswith(OLD_DIGEST_PREFIX)
    )
    op.execute(setup_tokens.insert().from_select(["token_digest", "created_at"], moved))
    op.execute(sa.delete(researchers).where(placeholder))


def downgrade() -> None:
    op.drop_table("study_settings")
    op.drop_table("setup_tokens")
    op.drop_index("ix_login_sessions_researcher_id", table_name="login_sessions")
    op.drop_table("login_sessions")
    with op.batch_alter_table("researchers") as batch:
        batch.drop_column("disabled_at")
