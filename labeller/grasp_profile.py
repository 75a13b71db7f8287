"""A grasp profile: the robot actions, their rules and thresholds, read from JSON.

Apart from :mod:`labeller.grasp` (which applies the rules to masks) so that reading a
profile, which every ``Workspace.open`` does, imports neither NumPy nor OpenCV.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from common.errors import TeelabError

PROFILE_FILE = Path(__file__).resolve().parents[1] / "static" / "schema" / "grasp-tshirt.json"
WORKSPACE_PROFILE = "grasp-profile.json"
TAKES = {"centre": 1, "peak": 1, "ends": 2, "far-corners": 2}
FALLBACKS = {"halves-top": 1, "axis-top": 1, "peak": 1, "extremes": 2, "far-corners": 2}
# Share of the garment's extent along its axis that axis-top steps in from the wide end:
# about where the collar sits on a flat shirt (a rule's default ``step``).
AXIS_TOP_STEP = 0.12


@dataclass(frozen=True)
class Rule:
    states: tuple[str, ...]
    part: str
    take: str
    fallback: str
    # axis-top: the share of the mask's length it steps in from the shoulder end.
    step: float = AXIS_TOP_STEP
    # The part score this rule trusts; None: the profile's ``min_part_score``. A sleeve's
    # ends from an unsure sleeve can beat the mask's extremes where a collar cannot.
    min_part_score: float | None = None


@dataclass(frozen=True)
class Action:
    name: str
    points: int
    layers: tuple[str, ...]
    rules: tuple[Rule, ...]

    def rule_for(self, state: str) -> Rule | None:
        return next((r for r in self.rules if state in r.states), None)


@dataclass(frozen=True)
class GraspProfile:
    name: str
    margin: float
    min_part_score: float
    actions: tuple[Action, ...]
    min_garment_score: float = 0.25  # model instances under this are not garments to grasp
    # A garment whose layer is scored under this is not sure enough to be taken as lying
    # on top (the layer head says "top" for many covered garments, at low scores).
    min_layer_score: float = 0.0

    def part_floor(self, rule: Rule) -> float:
        """The least part score ``rule`` builds a point from."""
        return self.min_part_score if rule.min_part_score is None else rule.min_part_score

    def action(self, name: str) -> Action:
        for action in self.actions:
            if action.name == name:
                return action
        raise TeelabError(f"unknown grasp action {name!r}; known: {', '.join(self.names)}")

    @property
    def names(self) -> list[str]:
        return [a.name for a in self.actions]


def _rule(data: dict, where: str) -> Rule:
    try:
        floor = data.get("min_part_score")
        rule = Rule(tuple(data["states"]), str(data["part"]), str(data["take"]), str(data["fallback"]),
                    float(data.get("step", AXIS_TOP_STEP)), None if floor is None else float(floor))
    except (KeyError, TypeError, ValueError) as exc:
        raise TeelabError(f"{where}: a rule needs states, part, take and fallback, and a step or "
                          f"min_part_score is a number ({exc})") from None
    if not 0.0 <= rule.step < 0.5:
        raise TeelabError(f"{where}: step {rule.step:g} is not a share of the garment's length in 0..0.5")
    if rule.min_part_score is not None and not 0.0 <= rule.min_part_score <= 1.0:
        raise TeelabError(f"{where}: min_part_score {rule.min_part_score:g} is not a score in 0..1")
    if rule.take not in TAKES:
        raise TeelabError(f"{where}: take {rule.take!r} is not one of {', '.join(TAKES)}")
    if rule.fallback not in FALLBACKS:
        raise TeelabError(f"{where}: fallback {rule.fallback!r} is not one of {', '.join(FALLBACKS)}")
    if TAKES[rule.take] != FALLBACKS[rule.fallback]:
        raise TeelabError(f"{where}: take {rule.take!r} and fallback {rule.fallback!r} give different "
                          "numbers of points")
    return rule


def parse_profile(data: dict, where: str) -> GraspProfile:
    """A profile from its JSON; anything malformed is a one-line TeelabError naming ``where``."""
    if not isinstance(data, dict) or not isinstance(data.get("actions"), list):
        raise TeelabError(f"{where}: a grasp profile is an object with a list of actions")
    actions = []
    for entry in data["actions"]:
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise TeelabError(f"{where}: every action needs a name")
        at = f"{where}: action {entry['name']!r}"
        rules = tuple(_rule(r, at) for r in entry.get("rules", []) if isinstance(r, dict))
        try:
            points = int(entry.get("points", 1))
        except (TypeError, ValueError):
            raise TeelabError(f"{at}: points is a whole number") from None
        if any(TAKES[r.take] != points for r in rules):
            raise TeelabError(f"{at}: every rule must give {points} point(s)")
        actions.append(Action(entry["name"], points, tuple(entry.get("layers", ["top"])), rules))
    keys = (("margin", 0.03), ("min_part_score", 0.25), ("min_garment_score", 0.25), ("min_layer_score", 0.0))
    try:
        numbers = [float(data.get(key, default)) for key, default in keys]
    except (TypeError, ValueError):
        raise TeelabError(f"{where}: {', '.join(k for k, _ in keys)} are numbers") from None
    return GraspProfile(str(data.get("profile", "custom")), numbers[0], numbers[1], tuple(actions), *numbers[2:])


def load_profile(path: Path | None = None, workspace: Path | None = None) -> GraspProfile:
    """``path``, else the workspace's ``grasp-profile.json`` if it has one, else the shipped profile."""
    if path is None and workspace is not None and (Path(workspace) / WORKSPACE_PROFILE).is_file():
        path = Path(workspace) / WORKSPACE_PROFILE
    path = Path(path or PROFILE_FILE)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise TeelabError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise TeelabError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    return parse_profile(data, str(path))


def grasp_categories(profile: GraspProfile, names: list[str] | tuple[str, ...] | None = None) -> list[dict]:
    """COCO keypoint categories, ids 1..n: the profile's actions, or ``names`` in that order
    (a store's grasp classes); an action the profile no longer names keeps one point."""
    points = {a.name: a.points for a in profile.actions}
    return [{"id": i + 1, "name": name, "supercategory": "grasp",
             "keypoints": [f"p{k + 1}" for k in range(points.get(name, 1))], "skeleton": []}
            for i, name in enumerate(profile.names if names is None else names)]
