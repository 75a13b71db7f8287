"""Image locks with expiry, and the version check every change makes first.

A change starts with one conditional UPDATE that bumps the image's version only if the
version is the one the change was made on and no one else holds the image. On SQLite
the write transaction already holds the write lock; on PostgreSQL the row lock lasts to
the commit. Either way two changes from the same version cannot both win.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import case, or_, update
from sqlalchemy.orm import Session

from common.clock import utcnow
from common.errors import TeelabError
from db.models import Image
from labeller.workspace import Workspace

LOCK_TTL_S = 600


class StaleEditError(TeelabError):
    """The image changed after the version an edit was made on."""


class ImageHeldError(TeelabError):
    """Another annotator holds the image."""


@dataclass(frozen=True)
class ImageLock:
    image_id: int
    user: str
    until: datetime


def free_for(user: str, now: datetime):
    return or_(Image.locked_by.is_(None), Image.locked_by == user, Image.locked_until < now)


def claim(session: Session, image_id: int, version: int, user: str) -> Image:
    """Bumps ``image_id``'s version from ``version`` and returns the image, or raises
    :class:`StaleEditError` / :class:`ImageHeldError`. Call first in a write transaction."""
    now = utcnow()
    result = session.execute(
        update(Image)
        .where(Image.id == image_id, Image.version == version, free_for(user, now))
        .values(version=Image.version + 1,
                locked_until=case((Image.locked_by == user, now + timedelta(seconds=LOCK_TTL_S)),
                                  else_=Image.locked_until))
        .execution_options(synchronize_session=False))
    image = session.get(Image, image_id, populate_existing=True)
    if result.rowcount == 1:
        return image
    if image is None:
        raise TeelabError(f"no image {image_id} in the store")
    if image.locked_by not in (None, user) and image.locked_until and image.locked_until >= now:
        raise ImageHeldError(f"image {image_id} is held by {image.locked_by} until "
                             f"{image.locked_until:%H:%M:%S} UTC")
    raise StaleEditError(f"image {image_id} changed since version {version} (it is at "
                         f"version {image.version} now); reload it and edit again")


def try_lock(session: Session, image_id: int, user: str, ttl_s: float = LOCK_TTL_S) -> bool:
    """Takes or renews ``user``'s lock on the image if it is free; True on success."""
    now = utcnow()
    result = session.execute(
        update(Image).where(Image.id == image_id, free_for(user, now))
        .values(locked_by=user, locked_until=now + timedelta(seconds=ttl_s))
        .execution_options(synchronize_session=False))
    if result.rowcount == 1:
        session.execute(update(Image).where(Image.locked_by == user, Image.id != image_id)
                        .values(locked_by=None, locked_until=None)
                        .execution_options(synchronize_session=False))
        return True
    return False


def lock_image(ws: Workspace, user: str, image_id: int, ttl_s: float = LOCK_TTL_S) -> ImageLock:
    """Holds the image for ``user`` (and lets go of any other image they held)."""
    with ws.write() as session:
        if try_lock(session, image_id, user, ttl_s):
            image = session.get(Image, image_id, populate_existing=True)
            return ImageLock(image_id, user, image.locked_until)
        image = session.get(Image, image_id)
        if image is None:
            raise TeelabError(f"no image {image_id} in the store")
        raise ImageHeldError(f"image {image_id} is held by {image.locked_by} until "
                             f"{image.locked_until:%H:%M:%S} UTC")


def release_image(ws: Workspace, user: str, image_id: int | None = None) -> None:
    """Lets go of ``user``'s lock on ``image_id`` (or on every image they hold)."""
    with ws.write() as session:
        condition = [Image.locked_by == user]
        if image_id is not None:
            condition.append(Image.id == image_id)
        session.execute(update(Image).where(*condition).values(locked_by=None, locked_until=None)
                        .execution_options(synchronize_session=False))
