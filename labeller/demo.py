"""The demo workspace: shipped photos, synthetic piles, the shipped checkpoint, proposals.

Building it twice changes nothing: imports skip images they already hold, the shipped
version is registered once, and pre-annotation with the same version is a no-op.

The queue opens on what the shipped model does well: the photo with its surest proposals
first, the other photos next, the synthetic scenes (which it finds harder) last.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import select

from common.errors import TeelabError
from common.status import VersionStatus
from db.models import Image
from labeller.importer import import_source
from labeller.opening import open_workspace
from labeller.preannotate import preannotate
from labeller.queue import set_priorities
from labeller.synthetic import generate_dataset
from labeller.versions import (
    active_model_version,
    list_model_versions,
    register_model_version,
    update_model_version,
)
from labeller.workspace import Workspace
from model.checkpoint import checkpoint_paths, copy_checkpoint, read_meta
from static import STATIC_DIR

DEMO_PHOTOS = STATIC_DIR / "demo" / "images"
SHIPPED_MODEL = STATIC_DIR / "models" / "teelab-tshirt-n"
SHIPPED_VERSION = "teelab-tshirt-n"
DEMO_SYNTH_SEED = 2026  # the shipped model trained on other seeds, so these scenes are unseen
DEMO_SCENES = ["pile", "side-view", "single", "touching", "gaps", "same-color"]
# Queue priorities (``label`` order, higher first); the scenes keep 0.
OPENER_PRIORITY, PHOTO_PRIORITY = 2, 1


@dataclass
class DemoReport:
    photos_added: int = 0
    scenes_added: int = 0
    proposals: dict[str, int] = field(default_factory=dict)
    images_annotated: int = 0
    version: str = SHIPPED_VERSION
    notes: list[str] = field(default_factory=list)


def build_demo(path: Path, db_url: str | None = None, scenes: int = 40,
               device: str = "cpu") -> tuple[Workspace, DemoReport]:
    """Creates (or reuses) the demo workspace at ``path`` and pre-annotates it."""
    weights, meta_file = checkpoint_paths(SHIPPED_MODEL)
    if not weights.exists() or not meta_file.exists():
        raise TeelabError(f"the shipped checkpoint {weights.name} is missing from {weights.parent}")
    ws = open_workspace(Path(path), db_url, create=True)
    report = DemoReport()
    report.photos_added = len(import_source(ws, DEMO_PHOTOS, "images").added)
    synth_dir = ws.runs_dir / "demo-synth"
    if not (synth_dir / "state.json").exists():
        generate_dataset(synth_dir, scenes, seed=DEMO_SYNTH_SEED, imgsz=640, scenes=DEMO_SCENES,
                         force=True, progress=True)
    report.scenes_added = len(import_source(ws, synth_dir / "images", "images").added)
    _register_shipped(ws)
    result = preannotate(ws, SHIPPED_VERSION, device=device)
    report.proposals = dict(result.proposals)
    report.images_annotated = result.stored
    _photos_first(ws)
    return ws, report


def _register_shipped(ws: Workspace) -> None:
    target = ws.models_dir / SHIPPED_VERSION
    known = next((v for v in list_model_versions(ws) if v.name == SHIPPED_VERSION), None)
    if known is not None:
        # A workspace left by an older teelab may hold a checkpoint path that resolves
        # nowhere (it was stored relative to the working directory): point it home again.
        stored = known.checkpoint_path(ws)
        if stored is None or not checkpoint_paths(stored)[0].is_file():
            copy_checkpoint(SHIPPED_MODEL, target)
            update_model_version(ws, SHIPPED_VERSION, checkpoint=target)
        return
    copy_checkpoint(SHIPPED_MODEL, target)
    meta = read_meta(target)
    status = VersionStatus.ACTIVE if active_model_version(ws) is None else VersionStatus.CANDIDATE
    register_model_version(ws, SHIPPED_VERSION, checkpoint=target, status=status,
                           metrics=meta.get("metrics", {}), meta={"shipped": True})


def _photos_first(ws: Workspace) -> None:
    """Raises the photos above the scenes in the ``label`` queue, and above them the photo
    whose proposals the model is surest of (its least sure proposal is the surest)."""
    photo_names = {p.name for p in DEMO_PHOTOS.iterdir()}
    with ws.session() as session:
        rows = session.execute(select(Image.id, Image.file_name, Image.uncertainty,
                                      Image.n_proposed)).all()
    photos = [row for row in rows if row.file_name in photo_names]
    priorities = {row.id: PHOTO_PRIORITY for row in photos}
    proposed = [row for row in photos if row.n_proposed]
    if proposed:
        opener = min(proposed, key=lambda row: (row.uncertainty, row.id))
        priorities[opener.id] = OPENER_PRIORITY
    set_priorities(ws, priorities)
