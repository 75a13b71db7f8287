import pytest

from common.errors import TeelabError
from model.net.tasks import TaskSpec, parse_task_token

STATE = TaskSpec("state", "segment", ("flat", "strip"))


def test_named_task_comes_from_the_schema():
    assert parse_task_token("state", {"state": STATE}) is STATE


def test_inline_task_gets_numbered_classes():
    spec = parse_task_token("coco:segment:80", {})
    assert (spec.name, spec.type, spec.num_classes) == ("coco", "segment", 80)


@pytest.mark.parametrize("token", ["nope", "coco:segment", "coco:segment:0", "coco:blob:3"])
def test_bad_task_tokens_are_refused(token):
    with pytest.raises(TeelabError):
        parse_task_token(token, {"state": STATE})


def test_spec_json_round_trip():
    pose = TaskSpec("hands", "pose", ("hand",), kpt_shape=(4, 3))
    assert TaskSpec.from_json(pose.to_json()) == pose
