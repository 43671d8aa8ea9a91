"""jobs: which Ray node and worker process ran a job

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.add_column(sa.Column("node_id", sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column("worker_pid", sa.Integer(), nullable=True))
    with op.batch_alter_table("ratios", schema=None) as batch_op:
        batch_op.create_index("ix_ratios_experiment_method", ["experiment_id", "method"])


def downgrade() -> None:
    with op.batch_alter_table("ratios", schema=None) as batch_op:
        batch_op.drop_index("ix_ratios_experiment_method")
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.drop_column("worker_pid")
        batch_op.drop_column("node_id")
