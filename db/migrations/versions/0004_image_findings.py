"""The consistency findings of each image, kept beside ``n_findings``.

They are computed once per write with the rest of the summary, so that opening an image
reads them instead of checking its shapes again. Rows migrated here hold none until the
workspace recomputes their summaries (the summary rules' version rises with this).

Revision ID: 0004
Revises: 0003
Create Date: 2027-01-10
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("images") as batch:
        batch.add_column(sa.Column("findings", sa.JSON(), nullable=False, server_default="[]"))


def downgrade() -> None:
    with op.batch_alter_table("images") as batch:
        batch.drop_column("findings")
