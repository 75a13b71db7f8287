"""A garment's full (amodal) outline beside its visible polygon.

Synthetic data knows it; a person's outline becomes it when a reorder of the pile cuts
the visible polygon. Layer order uses it to give back what a garment sent down hid.
Rows migrated here have none (NULL: unknown).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-21
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("shapes") as batch:
        batch.add_column(sa.Column("amodal_polygon", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("shapes") as batch:
        batch.drop_column("amodal_polygon")
