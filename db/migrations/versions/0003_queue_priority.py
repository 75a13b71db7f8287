"""A per-image queue priority that the ``label`` order reads before uncertainty.

Images keep priority 0 unless something (the demo) raises it.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def _label_index(*columns) -> None:
    op.create_index("ix_images_label_queue", "images", list(columns))


def upgrade() -> None:
    with op.batch_alter_table("images") as batch:
        batch.add_column(sa.Column("priority", sa.Integer(), nullable=False, server_default="0"))
    op.drop_index("ix_images_label_queue", table_name="images")
    images = sa.table("images", sa.column("status"), sa.column("priority"),
                      sa.column("uncertainty"), sa.column("id"))
    _label_index(images.c.status, images.c.priority.desc(), images.c.uncertainty.desc(),
                 images.c.id)


def downgrade() -> None:
    op.drop_index("ix_images_label_queue", table_name="images")
    with op.batch_alter_table("images") as batch:
        batch.drop_column("priority")
    images = sa.table("images", sa.column("status"), sa.column("uncertainty"), sa.column("id"))
    _label_index(images.c.status, images.c.uncertainty.desc(), images.c.id)
