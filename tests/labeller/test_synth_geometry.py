"""The t-shirt geometry and the fold mechanics under the synthetic labels."""

from __future__ import annotations

import numpy as np
import pytest

from labeller.synthetic.fold import (
    Piece,
    clip_half_plane,
    flat_pieces,
    fold,
    polygon_area,
    reflection,
    scale_garment,
)
from labeller.synthetic.labels import MAP_BOTTOM, MAP_COLLAR, MAP_TOP, STATES
from labeller.synthetic.shirt import PART_LOWER, PART_UPPER, SIDE_BOTH, sample_shape, shirt_regions
from labeller.synthetic.states import fold_garment, part_codes

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])


def _piece(polygon: np.ndarray, part: int = PART_UPPER, layer: int = 0) -> Piece:
    return Piece(part, SIDE_BOTH, 0, polygon, np.eye(3), layer=layer)


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def test_a_cut_splits_a_polygon_into_two_halves_of_the_right_area():
    keep = clip_half_plane(SQUARE, np.array([3.0, 0.0]), np.array([1.0, 0.0]))
    cut = clip_half_plane(SQUARE, np.array([3.0, 0.0]), np.array([-1.0, 0.0]))
    assert polygon_area(keep) == pytest.approx(30.0)
    assert polygon_area(cut) == pytest.approx(70.0)
    assert clip_half_plane(SQUARE, np.array([20.0, 0.0]), np.array([1.0, 0.0])) is SQUARE
    assert clip_half_plane(SQUARE, np.array([-5.0, 0.0]), np.array([1.0, 0.0])) is None


def test_a_reflection_fixes_its_line_and_undoes_itself():
    m = reflection(np.array([2.0, 1.0]), np.array([1.0, 1.0]) / np.sqrt(2))
    assert np.allclose(m @ m, np.eye(3))
    on_line = np.array([2.0 + 3.0, 1.0 - 3.0, 1.0])
    assert np.allclose(m @ on_line, on_line)


def test_folding_over_flips_the_face_and_lays_the_piece_on_top():
    over = fold([_piece(SQUARE)], (5.0, 0.0), (1.0, 0.0), over=True)
    assert sorted((p.face, p.layer, p.moved_last) for p in over) == [(-1, 1, True), (1, 0, False)]
    moved = next(p for p in over if p.moved_last)
    assert moved.polygon[:, 0].min() == pytest.approx(0.0) and moved.polygon[:, 0].max() == pytest.approx(5.0)
    under = fold([_piece(SQUARE)], (5.0, 0.0), (1.0, 0.0), over=False)
    assert sorted(p.layer for p in under) == [-1, 0]


def test_folding_a_stack_over_reverses_its_layer_order():
    stack = [_piece(SQUARE, PART_UPPER, 0), _piece(SQUARE, PART_LOWER, 1)]
    folded = fold(stack, (5.0, 0.0), (1.0, 0.0), over=True)
    moved = {p.part: p.layer for p in folded if p.moved_last}
    assert moved[PART_LOWER] < moved[PART_UPPER]  # what lay on top now lies lowest of the flap
    assert min(moved.values()) > 1


def test_every_region_of_the_flat_shirt_is_convex():
    shape = sample_shape(np.random.default_rng(0), 300.0)
    for region in shirt_regions(shape):
        p = region.polygon
        turns = [_cross(p[(i + 1) % len(p)] - p[i], p[(i + 2) % len(p)] - p[(i + 1) % len(p)]) for i in range(len(p))]
        assert all(t >= -1e-6 for t in turns) or all(t <= 1e-6 for t in turns), region.part


@pytest.mark.parametrize("state", STATES)
def test_folds_keep_the_cloth_area_and_record_their_history(state):
    for seed in range(12):
        rng = np.random.default_rng(seed)
        shape = sample_shape(rng, 300.0)
        flat = sum(polygon_area(p.polygon) for p in flat_pieces(shirt_regions(shape)))
        garment = fold_garment(state, shape, rng)
        # slivers under a quarter pixel are dropped at each cut, nothing else is lost
        assert sum(polygon_area(p.polygon) for p in garment.pieces) == pytest.approx(flat, abs=2.0)
        folds = [step["fold"] for step in garment.history]
        if state == "flat":
            assert set(folds) <= {"corner"}
        elif state == "strip":
            assert folds.count("side") == 2 and "across" not in folds
        elif state == "fold-2":
            assert folds.count("across") == 1
        elif state == "fold-4":
            assert folds.count("across") == 1 and folds[-1] == "again"
        elif state == "fold-s":
            assert folds.count("side") == 2 and folds[-1] == "across"
        else:
            assert set(folds) == {"crumple"} and garment.history[-1]["direction"] == "over"
        assert (garment.on_top is not None) == ("across" in folds)


def test_part_codes_swap_halves_only_when_the_hem_half_ends_on_top():
    shape = sample_shape(np.random.default_rng(3), 300.0)
    for seed in range(40):
        garment = fold_garment("fold-2", shape, np.random.default_rng(seed))
        for piece in garment.pieces:
            visual, actual = part_codes(piece, garment, "fold-2")
            assert actual == {PART_UPPER: MAP_TOP, PART_LOWER: MAP_BOTTOM}.get(piece.part, actual)
            if garment.on_top == "hem-half" and actual in (MAP_TOP, MAP_BOTTOM):
                assert visual == ({MAP_TOP, MAP_BOTTOM} - {actual}).pop()
            else:
                assert visual == actual
            if actual == MAP_COLLAR:
                assert visual == MAP_COLLAR


def test_a_stack_calls_the_last_drop_top_half_in_both_conventions():
    shape = sample_shape(np.random.default_rng(4), 300.0)
    garment = fold_garment("stack", shape, np.random.default_rng(4))
    body = [p for p in garment.pieces if p.part in (PART_UPPER, PART_LOWER)]
    for piece in body:
        visual, actual = part_codes(piece, garment, "stack")
        assert visual == actual == (MAP_TOP if piece.moved_last else MAP_BOTTOM)
    assert any(p.moved_last for p in body) and any(not p.moved_last for p in body)


def test_scaling_a_folded_garment_scales_where_every_material_point_lies():
    rng = np.random.default_rng(5)
    shape = sample_shape(rng, 300.0)
    garment = fold_garment("fold-4", shape, rng)
    small = scale_garment(garment, 0.5)
    point = np.array([12.0, 40.0, 1.0])
    for before, after in zip(garment.pieces, small.pieces, strict=True):
        assert np.allclose(after.polygon, before.polygon * 0.5)
        assert np.allclose(after.transform @ (point * [0.5, 0.5, 1.0]), (before.transform @ point) * [0.5, 0.5, 1.0])
    assert shape.scaled(0.5).length == pytest.approx(150.0) and shape.scaled(0.5).sleeve_angle == shape.sleeve_angle
