"""The promotion gate: no task may fall by more than the threshold or its split's noise,
and the mean over the tasks must rise."""

import pytest

from labeller.promotion import (
    DEFAULT_THRESHOLD,
    MIN_INSTANCES,
    NOISE,
    allowed_fall,
    decide,
    task_score,
)


def metrics(images=10, **maps):
    """eval-shaped metrics; a value (segm, bbox) or a float for segm only."""
    tasks = {}
    for task, value in maps.items():
        segm, bbox = value if isinstance(value, tuple) else (value, value)
        entry = {"images": images, "bbox": {"map": bbox, "map50": bbox}}
        if segm is not None:
            entry["segm"] = {"map": segm, "map50": segm}
        tasks[task] = entry
    return {"tasks": tasks}


def test_one_task_up_none_down_promotes():
    decision = decide(metrics(state=0.30, layer=0.20), metrics(state=0.25, layer=0.20),
                      ["state", "layer"])
    assert decision.promote and decision.reason.startswith("promoted")
    assert {c.task: round(c.delta, 6) for c in decision.tasks} == {"state": 0.05, "layer": 0.0}
    assert DEFAULT_THRESHOLD == 0.005


@pytest.mark.parametrize("drop,promoted", [(0.0049, True), (0.0051, False)])
def test_a_drop_beyond_half_a_point_blocks(drop, promoted):
    decision = decide(metrics(state=0.40, layer=0.30 - drop), metrics(state=0.30, layer=0.30),
                      ["state", "layer"])
    assert decision.promote is promoted
    if not promoted:
        assert "layer mask mAP50-95 fell 0.51 points (30.00 -> 29.49)" in decision.reason


def test_nothing_better_stays_candidate_and_threshold_is_settable():
    same = metrics(state=0.3)
    assert decide(same, same, ["state"]).reason == ("kept as candidate: no gain on average "
                                                    "over the tasks on the validation split "
                                                    "(+0.00 points)")
    worse = decide(metrics(state=0.5, layer=0.28), metrics(state=0.3, layer=0.30),
                   ["state", "layer"], threshold=0.03)
    assert worse.promote


def test_detect_tasks_compare_box_map_and_new_tasks_start_from_zero():
    candidate = metrics(state=(0.3, 0.4), boxes=(None, 0.2))
    active = metrics(state=(0.3, 0.4), boxes=(None, 0.25))
    decision = decide(candidate, active, ["state", "boxes"])
    assert not decision.promote and "boxes box mAP50-95 fell 5.00 points" in decision.reason
    assert task_score(candidate, "boxes") == ("bbox", 0.2)
    grown = decide(metrics(state=0.3, extra=0.1), metrics(state=0.3), ["state", "extra"])
    assert grown.promote and {c.task: c.active for c in grown.tasks}["extra"] == 0.0


def test_without_validation_images_nothing_is_promoted():
    empty = metrics(images=0, state=0.0)
    assert not decide(empty, metrics(images=0, state=0.0), ["state"]).promote
    assert "no labelled images" in decide(empty, empty, ["state"]).reason
    assert "no task could be scored" in decide({}, metrics(state=0.1), ["state"]).reason


def counted(n, **maps):
    """metrics() with ``n`` validation instances per task."""
    doc = metrics(**maps)
    for entry in doc["tasks"].values():
        entry["instances"] = n
    return doc


def test_on_too_few_validation_instances_neither_a_fall_nor_a_rise_counts():
    # One validation image of a young workspace: 5 garments, state falls 11 points.
    fall = decide(counted(5, state=0.23, layer=0.49), counted(5, state=0.34, layer=0.45),
                  ["state", "layer"])
    assert not fall.promote
    assert fall.reason.startswith("kept as candidate: the validation split is too small")
    assert "state is on 5 validation instances, too few to judge (fewer than 15)" in fall.reason
    # The same numbers the other way round: a rise on 5 garments is noise too.
    rise = decide(counted(5, state=0.34, layer=0.49), counted(5, state=0.23, layer=0.45),
                  ["state", "layer"])
    assert not rise.promote and "too small to judge" in rise.reason
    enough = decide(counted(MIN_INSTANCES, state=0.23, layer=0.49),
                    counted(MIN_INSTANCES, state=0.34, layer=0.45), ["state", "layer"])
    assert not enough.promote and "state mask mAP50-95 fell 11.00 points" in enough.reason
    up = decide(counted(MIN_INSTANCES, state=0.34, layer=0.49),
                counted(MIN_INSTANCES, state=0.23, layer=0.45), ["state", "layer"])
    assert up.promote and up.reason == "promoted: mAP50-95 points state +11.00, layer +4.00"


def test_a_fall_within_a_small_splits_noise_does_not_block_but_the_mean_must_rise():
    # 40 instances (eight piles): two near-identical models differ by about 3 points there.
    assert allowed_fall(DEFAULT_THRESHOLD, 40) == pytest.approx(NOISE / 40 ** 0.5)
    assert allowed_fall(DEFAULT_THRESHOLD, 10_000) == DEFAULT_THRESHOLD
    assert allowed_fall(DEFAULT_THRESHOLD, None) == DEFAULT_THRESHOLD
    wobble = decide(counted(40, state=0.28, layer=0.35), counted(40, state=0.30, layer=0.30),
                    ["state", "layer"])
    assert wobble.promote, wobble.reason
    assert wobble.reason == "promoted: mAP50-95 points state -2.00, layer +5.00"
    no_gain = decide(counted(40, state=0.28, layer=0.31), counted(40, state=0.30, layer=0.30),
                     ["state", "layer"])
    assert not no_gain.promote and "no gain on average" in no_gain.reason
    beyond = decide(counted(40, state=0.26, layer=0.40), counted(40, state=0.30, layer=0.30),
                    ["state", "layer"])
    assert not beyond.promote
    assert "state mask mAP50-95 fell 4.00 points (30.00 -> 26.00), more than the allowed " \
        "3.16" in beyond.reason
    # On a large split the half-point rule holds as before.
    big = decide(counted(10_000, state=0.294, layer=0.40),
                 counted(10_000, state=0.30, layer=0.30), ["state", "layer"])
    assert not big.promote and "more than the allowed 0.50" in big.reason


def test_a_judged_task_decides_beside_one_with_too_few_instances():
    candidate, active = counted(40, state=0.34), counted(40, state=0.30)
    candidate["tasks"]["layer"] = counted(5, layer=0.10)["tasks"]["layer"]
    active["tasks"]["layer"] = counted(5, layer=0.40)["tasks"]["layer"]
    decision = decide(candidate, active, ["state", "layer"])
    assert decision.promote, decision.reason
    assert "layer is on 5 validation instances, too few to judge" in decision.reason
    # A task the active model lacks can only gain: it is judged on any number.
    new_task = decide(counted(5, state=0.30, extra=0.1), counted(5, state=0.30), ["state", "extra"])
    assert new_task.promote and "extra +10.00" in new_task.reason
