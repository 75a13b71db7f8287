"""Keypoints on shapes, for tasks of kind ``keypoints`` (grasp points, DESIGN section 2).

A keypoints shape keeps its points as COCO does, ``[x1, y1, v1, x2, y2, v2, ...]`` in
original image pixels, and an empty polygon; ``model_keypoints`` keeps what the model
proposed once a person moves a point. Other shapes leave both NULL.

Revision ID: 0005
Revises: 0004
Create Date: 2027-01-05
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("shapes") as batch:
        batch.add_column(sa.Column("keypoints", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("model_keypoints", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("shapes") as batch:
        batch.drop_column("model_keypoints")
        batch.drop_column("keypoints")
