"""sweep_trials.position: a trial's index in its sweep's expanded search order

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-14

The sweep report orders its variants by this column instead of expanding the search again;
rows recorded before it existed keep NULL (the report lists them after the others, by id)
until their sweep runs again.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("sweep_trials", schema=None) as batch_op:
        batch_op.add_column(sa.Column("position", sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("sweep_trials", schema=None) as batch_op:
        batch_op.drop_column("position")
