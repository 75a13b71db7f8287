"""The real-texture pile benchmark and the real cloth on synthetic shirts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from labeller.synthetic.benchmark import BENCH_PILE, BENCH_SOURCE, write_pile_benchmark
from labeller.synthetic.cloth import Patch, patch_of, photo_face
from labeller.synthetic.fabric import sample_fabric
from labeller.synthetic.paste import PastePool
from labeller.synthetic.scene import PileStyle, ShirtMaker, render_scene

pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "piles"
    write_pile_benchmark(out, n=8)
    return out, {t: json.loads((out / f"{t}.json").read_text()) for t in ("state", "layer")}


def test_every_image_is_val_and_holds_a_pile_of_two_to_eight(bench):
    _, docs = bench
    images = docs["state"]["images"]
    assert len(images) == 8 and {img["split"] for img in images} == {"val"}
    per_image = np.bincount([a["image_id"] for a in docs["state"]["annotations"]])[1:]
    assert per_image.min() >= 2 and per_image.max() <= 8


def test_real_garments_without_parts_write_no_grasp_truth(bench):
    # An empty grasp.json made `teelab eval --data PILES` stop with "no image of split val".
    out, _ = bench
    assert not (out / "grasp.json").exists()


def test_layer_is_occluded_exactly_when_part_of_the_garment_is_hidden(bench):
    _, docs = bench
    names = {c["id"]: c["name"] for c in docs["layer"]["categories"]}
    fractions = []
    for ann in docs["layer"]["annotations"]:
        fraction = ann["occluded_fraction"]
        fractions.append(fraction)
        assert 0.0 <= fraction <= 1.0 - BENCH_PILE.keep + 1e-6
        assert (names[ann["category_id"]] == "occluded") == (fraction > 0)
    assert max(fractions) > 0.5  # heavy overlap is there


def test_the_same_call_writes_the_same_bytes(bench, tmp_path):
    out, _ = bench
    again = tmp_path / "again"
    write_pile_benchmark(again, n=8)
    for name in ("state.json", "layer.json", "images/synth_000005.jpg"):
        assert (again / name).read_bytes() == (out / name).read_bytes()


def test_occluded_fraction_is_what_the_camera_does_not_see():
    pool = PastePool.from_path(BENCH_SOURCE)
    scene = render_scene("pile", np.random.default_rng([7, 1]), 320, maker=pool, pile=BENCH_PILE)
    for index, garment in enumerate(scene.garments):
        full = scene.layout.amodal(index).sum()
        seen = (scene.ids == index + 1).sum()
        assert garment.covered == pytest.approx(1.0 - seen / full, abs=1e-3)


def test_a_patch_lies_inside_its_garment():
    rng = np.random.default_rng(0)
    mask = np.zeros((120, 90), bool)
    mask[10:110, 20:80] = True
    rgb = np.where(mask[..., None], 200, 0).astype(np.uint8) + rng.integers(0, 20, (120, 90, 3)).astype(np.uint8)
    patch = patch_of(rgb, mask)
    assert patch is not None and patch.rgb.shape[0] >= 40
    assert patch.rgb.min() >= 200  # not one table (0) pixel in it
    assert patch_of(rgb, np.zeros_like(mask)) is None


def test_a_textured_shirt_wears_the_patch():
    class OnePatch:
        def sample(self, rng):
            return Patch(rgb=np.full((64, 64, 3), (20, 200, 40), np.uint8), garment_length=200.0)

    rng = np.random.default_rng(3)
    fabrics = [sample_fabric(rng, textures=OnePatch()) for _ in range(40)]
    assert 10 < sum(f.photo is not None for f in fabrics) < 40  # a share, not all
    face = photo_face(OnePatch().sample(rng), (50, 70), 200.0, rng)
    assert face.shape == (50, 70, 3) and (face == (20, 200, 40)).all()
    photo = next(f for f in fabrics if f.photo is not None)
    sprite = ShirtMaker()(np.random.default_rng(5), 150.0, "flat", fabric=photo)
    colours = sprite.rgb[sprite.mask].astype(float)
    # Shaded by wrinkles and grain, but the patch's green, not a palette colour.
    assert (colours[:, 1] > 2 * colours[:, 2]).mean() > 0.8


def test_camera_effects_change_pixels_never_labels():
    plain = render_scene("pile", np.random.default_rng([3, 3]), 160)
    shot = render_scene("pile", np.random.default_rng([3, 3]), 160, pile=PileStyle(camera=True))
    assert (shot.ids == plain.ids).all()
    assert [g.layer for g in shot.garments] == [g.layer for g in plain.garments]
    assert np.abs(shot.image.astype(int) - plain.image).mean() > 1.0
