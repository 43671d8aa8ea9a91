"""agents.environment: the versions, CPU kernels and CPU an agent was trained with

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-21

A nullable JSON column filled from each train job's result (ccalib.agents.environment).
Agents recorded before it existed keep NULL: the report lists them as "not recorded".
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("agents", schema=None) as batch_op:
        batch_op.add_column(sa.Column("environment", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("agents", schema=None) as batch_op:
        batch_op.drop_column("environment")
