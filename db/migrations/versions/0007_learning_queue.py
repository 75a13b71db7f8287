"""The learning queue orders: per-image doubt and ranks, and the image embeddings.

``doubt`` (the ``uncertain`` order), ``diverse_rank`` and ``mix_rank`` are written when an
image is pre-annotated; rows migrated here keep doubt 0 and the last rank until then.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-21
"""

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

RANK_LAST = 2**31 - 1
RANKS = ("diverse_rank", "mix_rank")


def upgrade() -> None:
    with op.batch_alter_table("images") as batch:
        batch.add_column(sa.Column("doubt", sa.Float(), nullable=False, server_default="0"))
        for name in RANKS:
            batch.add_column(sa.Column(name, sa.Integer(), nullable=False,
                                       server_default=str(RANK_LAST)))
    images = sa.table("images", sa.column("status"), sa.column("doubt"), sa.column("id"),
                      *(sa.column(name) for name in RANKS))
    op.create_index("ix_images_uncertain_queue", "images",
                    [images.c.status, images.c.doubt.desc(), images.c.id])
    op.create_index("ix_images_diverse_queue", "images",
                    [images.c.status, images.c.diverse_rank, images.c.id])
    op.create_index("ix_images_mix_queue", "images",
                    [images.c.status, images.c.mix_rank, images.c.id])
    op.create_table(
        "image_embeddings",
        sa.Column("image_id", sa.Integer(), sa.ForeignKey("images.id", ondelete="CASCADE"),
                  primary_key=True),
        sa.Column("model_version_id", sa.Integer(),
                  sa.ForeignKey("model_versions.id", ondelete="SET NULL"), nullable=True),
        sa.Column("vector", sa.JSON(), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("image_embeddings")
    for name in ("ix_images_mix_queue", "ix_images_diverse_queue", "ix_images_uncertain_queue"):
        op.drop_index(name, table_name="images")
    with op.batch_alter_table("images") as batch:
        for name in ("doubt", *RANKS):
            batch.drop_column(name)
