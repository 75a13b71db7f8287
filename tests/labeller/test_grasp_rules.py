"""The grasp rule function on hand-built garments: a covered collar, a missing sleeve, a stack."""

import json

import cv2
import numpy as np
import pytest

from common.errors import TeelabError
from labeller import grasp
from labeller.grasp import Garment, Part, load_profile, propose

SIZE = 320
PROFILE = load_profile()


def poly(points) -> np.ndarray:
    mask = np.zeros((SIZE, SIZE), np.uint8)
    cv2.fillPoly(mask, [np.array(points, np.int32)], 1)
    return mask.astype(bool)


def disc(cx, cy, r) -> np.ndarray:
    mask = np.zeros((SIZE, SIZE), np.uint8)
    cv2.circle(mask, (cx, cy), r, 1, -1)
    return mask.astype(bool)


def flat_shirt(dx: int = 0, sleeves: str = "both", collar_score: float = 0.9) -> Garment:
    """A front-up flat shirt: body 100..200 x 100..260, sleeves reaching out to x 40 and 260."""
    body = poly([(100 + dx, 100), (200 + dx, 100), (200 + dx, 260), (100 + dx, 260)])
    left = poly([(110 + dx, 100), (40 + dx, 130), (55 + dx, 165), (100 + dx, 150), (100 + dx, 110)])
    right = poly([(190 + dx, 100), (260 + dx, 130), (245 + dx, 165), (200 + dx, 150), (200 + dx, 110)])
    collar = np.zeros((SIZE, SIZE), np.uint8)
    cv2.ellipse(collar, (150 + dx, 100), (22, 18), 0, 0, 180, 1, -1)
    collar = collar.astype(bool)
    top = body & (np.arange(SIZE)[:, None] < 180)
    bottom = body & (np.arange(SIZE)[:, None] >= 180)
    parts = [Part("collar", collar_score, collar), Part("top-half", 0.8, top), Part("bottom-half", 0.8, bottom)]
    if sleeves in ("both", "left"):
        parts.append(Part("sleeve", 0.7, left & ~body))
    if sleeves in ("both", "right"):
        parts.append(Part("sleeve", 0.6, right & ~body))
    return Garment(1, "flat", "top", body | left | right, score=0.95, layer_score=0.9, parts=parts)


def inside(point, mask: np.ndarray) -> bool:
    x, y = point
    return bool(mask[int(y), int(x)])


def test_collar_centre_is_the_pick_top_point_with_the_product_of_scores():
    shirt = flat_shirt()
    (proposal,) = propose([shirt], PROFILE, "pick-top")
    collar = shirt.parts[0].mask
    centre = np.argwhere(collar).mean(axis=0)[::-1]
    assert np.hypot(*(np.array(proposal.points[0]) - centre)) < 4.0
    assert proposal.score == pytest.approx(0.95 * 0.9 * 0.9)
    assert proposal.rule == "pick-top: flat, centre of collar"
    assert not proposal.fallback


def test_point_keeps_the_margin_from_the_garment_edge():
    shirt = flat_shirt()
    (proposal,) = propose([shirt], PROFILE, "pick-top")
    x, y = proposal.points[0]
    ys, xs = np.nonzero(shirt.mask)
    margin = PROFILE.margin * np.hypot(ys.max() - ys.min() + 1, xs.max() - xs.min() + 1)
    # The collar's centre lies about 8 px below the neck line; the margin pulls it deeper.
    assert y - 100 >= margin - 1.0
    assert margin > 8.0


def test_covered_collar_is_never_proposed_under_the_other_garment():
    shirt = flat_shirt()
    # Another garment lies over the whole neck; the model's shirt mask still claims it.
    cover = poly([(115, 60), (185, 60), (185, 135), (115, 135)])
    other = Garment(2, "fold-4", "top", cover, score=0.99, layer_score=0.99)
    proposals = {p.garment_id: p for p in propose([shirt, other], PROFILE, "pick-top")}
    assert 1 in proposals
    point = proposals[1].points[0]
    assert not inside(point, cover), "a point under another garment was proposed"
    assert inside(point, shirt.mask)
    assert proposals[1].fallback and "no visible collar" in proposals[1].rule


def test_an_occluded_garment_gets_no_pick_top():
    shirt = flat_shirt()
    shirt.layer = "occluded"
    assert propose([shirt], PROFILE, "pick-top") == []


def test_missing_sleeve_falls_back_to_the_mask_across_from_the_seen_one():
    shirt = flat_shirt(sleeves="left")
    (proposal,) = propose([shirt], PROFILE, "spread")
    left, right = sorted(proposal.points)
    assert left[0] < 70 and right[0] > 230, proposal.points  # both sleeve ends, not the body
    assert proposal.fallback and "1 sleeve seen" in proposal.rule
    assert propose([shirt], PROFILE, "spread", fallback=False) == []


def test_two_sleeves_give_both_sleeve_ends():
    shirt = flat_shirt()
    (proposal,) = propose([shirt], PROFILE, "spread")
    left, right = sorted(proposal.points)
    assert left[0] < 70 and right[0] > 230
    assert not proposal.fallback
    assert proposal.score == pytest.approx(0.95 * 0.9 * 0.7 * 0.6)


def test_low_score_collar_falls_back_to_the_halves_and_says_why():
    shirt = flat_shirt(collar_score=0.1)
    (proposal,) = propose([shirt], PROFILE, "pick-top")
    assert proposal.fallback and "collar score 0.10 < 0.25" in proposal.rule
    assert "halves-top of top-half and bottom-half" in proposal.rule
    assert proposal.score == pytest.approx(0.95 * 0.9 * 0.8 * 0.8)
    # past the top half's centre (y 140), away from the bottom half's (y 220): near the neck
    x, y = proposal.points[0]
    assert abs(x - 150) < 3 and 100 < y < 125


def test_without_collar_and_halves_the_mask_axis_finds_the_shoulder_end():
    shirt = flat_shirt()
    shirt.parts = [p for p in shirt.parts if p.name == "sleeve"]
    (proposal,) = propose([shirt], PROFILE, "pick-top")
    assert "axis-top of garment mask (no visible collar)" in proposal.rule
    assert proposal.score == pytest.approx(0.95 * 0.9)
    assert proposal.points[0][1] < 180  # the shoulder end of the shirt, not the hem end


def test_fold_across_takes_the_hem_corners():
    shirt = flat_shirt()
    (proposal,) = propose([shirt], PROFILE, "fold-across")
    left, right = sorted(proposal.points)
    assert left[0] < 125 and right[0] > 175
    assert left[1] > 235 and right[1] > 235


def test_stack_takes_the_innermost_point_of_its_top_half():
    heap = disc(160, 160, 80)
    # The last drop: a round lump with a thin fold trailing off it, so that its innermost
    # point (the lump's centre) is not its centroid (pulled 10 px toward the fold).
    top = (disc(190, 150, 35) | poly([(110, 196), (190, 196), (190, 206), (110, 206)])) & heap
    stack = Garment(3, "stack", "top", heap, score=0.8, layer_score=0.7,
                    parts=[Part("top-half", 0.5, top), Part("bottom-half", 0.5, heap & ~top)])
    (proposal,) = propose([stack], PROFILE, "pick-top")
    x, y = proposal.points[0]
    assert np.hypot(x - 190, y - 150) < 4.0, proposal.points  # the heap's own centre is 30 px away
    centroid = np.argwhere(top).mean(axis=0)[::-1]
    assert np.hypot(*(centroid - (190, 150))) > 8.0  # so the test tells the peak from it
    assert proposal.score == pytest.approx(0.8 * 0.7 * 0.5)
    stack.parts = []
    (fallback,) = propose([stack], PROFILE, "pick-top")
    assert np.hypot(fallback.points[0][0] - 160, fallback.points[0][1] - 160) < 3.0
    assert fallback.fallback


def test_plain_dicts_work_like_garments():
    shirt = flat_shirt()
    as_dict = {"id": 7, "state": "flat", "layer": "top", "mask": shirt.mask, "score": 0.95, "layer_score": 0.9,
               "parts": [{"name": p.name, "score": p.score, "mask": p.mask} for p in shirt.parts]}
    (a,) = propose([as_dict], PROFILE, "pick-top")
    (b,) = propose([shirt], PROFILE, "pick-top")
    assert a.garment_id == 7 and a.points == b.points


def test_state_outside_every_rule_gets_nothing():
    shirt = flat_shirt()
    shirt.state = "fold-4"
    assert propose([shirt], PROFILE, "spread") == []


def test_profile_errors_are_one_line(tmp_path):
    data = json.loads(grasp.PROFILE_FILE.read_text())
    data["actions"][0]["rules"][0]["take"] = "middle"
    bad = tmp_path / "grasp-profile.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(TeelabError, match="take 'middle' is not one of"):
        load_profile(workspace=tmp_path)
    with pytest.raises(TeelabError, match="unknown grasp action 'wave'"):
        PROFILE.action("wave")
    data["actions"][0]["rules"][0].update(take="far-corners", fallback="far-corners")
    bad.write_text(json.dumps(data))
    with pytest.raises(TeelabError, match="must give 1 point"):
        load_profile(bad)


def test_workspace_profile_overrides_the_shipped_one(tmp_path):
    data = json.loads(grasp.PROFILE_FILE.read_text())
    data["actions"] = [a for a in data["actions"] if a["name"] == "spread"]
    (tmp_path / "grasp-profile.json").write_text(json.dumps(data))
    assert load_profile(workspace=tmp_path).names == ["spread"]
    assert load_profile(workspace=tmp_path / "none").names == ["pick-top", "spread", "fold-across"]


def test_a_top_layer_scored_under_min_layer_score_is_not_grasped():
    # The layer head calls many covered garments "top" at a low score: under the
    # profile's min_layer_score the garment is not sure to lie on top, so no pick-top.
    shirt = flat_shirt()
    shirt.layer_score = PROFILE.min_layer_score - 0.05
    assert propose([shirt], PROFILE, "pick-top") == []
    shirt.layer_score = PROFILE.min_layer_score + 0.05
    assert len(propose([shirt], PROFILE, "pick-top")) == 1


def test_axis_top_steps_in_by_the_rules_step(tmp_path):
    shirt = flat_shirt()
    shirt.parts = []
    data = json.loads(grasp.PROFILE_FILE.read_text())
    flat_rule = data["actions"][0]["rules"][0]
    points = {}
    for step in (0.05, 0.3):
        flat_rule["step"] = step
        (tmp_path / "p.json").write_text(json.dumps(data))
        (proposal,) = propose([shirt], load_profile(tmp_path / "p.json"), "pick-top")
        assert "axis-top of garment mask" in proposal.rule
        points[step] = proposal.points[0]
    # The shirt runs from y 100 (shoulders) to 260 (hem): the step is a share of that.
    assert abs(points[0.3][1] - points[0.05][1] - 0.25 * 160) < 8, points
    flat_rule["step"] = 0.7
    (tmp_path / "p.json").write_text(json.dumps(data))
    with pytest.raises(TeelabError, match="step 0.7 is not a share"):
        load_profile(tmp_path / "p.json")


def test_a_rules_own_min_part_score_overrides_the_profiles(tmp_path):
    shirt = flat_shirt()
    for part in shirt.parts:
        if part.name == "sleeve":
            part.score = 0.1  # under the profile's 0.25
    data = json.loads(grasp.PROFILE_FILE.read_text())
    spread = next(a for a in data["actions"] if a["name"] == "spread")
    spread["rules"][0].pop("min_part_score", None)  # the profile's 0.25
    (tmp_path / "p.json").write_text(json.dumps(data))
    (proposal,) = propose([shirt], load_profile(tmp_path / "p.json"), "spread")
    assert proposal.fallback and "sleeve score 0.10 < 0.25" in proposal.rule
    spread["rules"][0]["min_part_score"] = 0.05  # as shipped
    (tmp_path / "p.json").write_text(json.dumps(data))
    profile = load_profile(tmp_path / "p.json")
    (proposal,) = propose([shirt], profile, "spread")
    assert proposal.rule == "spread: flat, ends of sleeve" and not proposal.fallback
    assert proposal.score == pytest.approx(0.95 * 0.9 * 0.1 * 0.1)
    assert propose([shirt], PROFILE, "spread") == [proposal]
    # The other actions keep the profile's floor.
    shirt.parts[0].score = 0.1
    (pick,) = propose([shirt], profile, "pick-top")
    assert pick.fallback and "collar score 0.10 < 0.25" in pick.rule
    spread["rules"][0]["min_part_score"] = 1.5
    (tmp_path / "p.json").write_text(json.dumps(data))
    with pytest.raises(TeelabError, match="min_part_score 1.5 is not a score"):
        load_profile(tmp_path / "p.json")
