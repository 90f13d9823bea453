"""Closing the loop: parameters fitted to the study's log, the policies solved from them, the
researchers' switches between policies, and the policy each session ran on.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | Sequence[str] | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("sessions") as batch:
        batch.add_column(sa.Column("policy_id", sa.String(), nullable=True))
    op.create_table(
        "fits",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("requested_by", sa.String(), nullable=False),
        sa.Column("start_policy_id", sa.String(), nullable=False),
        sa.Column("params", sa.Text(), nullable=False),
        sa.Column("report", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_fits"),
    )
    op.create_table(
        "policies",
        sa.Column("id", sa.String(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("label", sa.String(), nullable=False),
        sa.Column("params", sa.Text(), nullable=False),
        sa.Column("policy", sa.Text(), nullable=False),
        sa.Column("fit_id", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(["fit_id"], ["fits.id"], name="fk_policies_fit_id_fits"),
        sa.PrimaryKeyConstraint("id", name="pk_policies"),
    )
    op.create_table(
        "policy_switches",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("switched_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("researcher", sa.String(), nullable=False),
        sa.Column("from_policy_id", sa.String(), nullable=False),
        sa.Column("to_policy_id", sa.String(), nullable=False),
        sa.ForeignKeyConstraint(
            ["from_policy_id"], ["policies.id"], name="fk_policy_switches_from_policy_id_policies"
        ),
        sa.ForeignKeyConstraint(
            ["to_policy_id"], ["policies.id"], name="fk_policy_switches_to_policy_id_policies"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_policy_switches"),
    )


def downgrade() -> None:
    op.drop_table("policy_switches")
    op.drop_table("policies")
    op.drop_table("fits")
    with op.batch_alter_table("sessions") as batch:
        batch.drop_column("policy_id")
