"""``teelab models``: the workspace's model versions, training runs and retrain schedule.

    teelab models list                      versions: parent, status, actions per reviewed
                                            image its proposals needed, mAP per task, gate reason
    teelab models promote VERSION           make VERSION active (promote or roll back), then
                                            pre-annotate the unreviewed images with it
    teelab models preannotate [VERSION]     pre-annotate the unreviewed images (default: active)
    teelab models runs                      training runs: status, progress, error
    teelab models schedule [--every N] [--interval M] [--on|--off]
"""

import argparse
import json

from app.argtypes import non_negative_int, positive_int
from app.commands.workspace_args import add_workspace_arguments
from common.errors import TeelabError

ACTIONS = ("list", "promote", "preannotate", "runs", "schedule")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=ACTIONS)
    p.add_argument("version", nargs="?", help="the version to promote or pre-annotate with")
    add_workspace_arguments(p)
    p.add_argument("--no-preannotate", action="store_true",
                   help="promote: leave the queue's proposals as they are")
    p.add_argument("--device", default=None, help="pre-annotation device (default: cuda if "
                                                  "present, else cpu)")
    p.add_argument("--every", type=positive_int, metavar="N",
                   help="schedule: retrain after N newly reviewed images")
    p.add_argument("--interval", type=non_negative_int, metavar="MINUTES",
                   help="schedule: at most one scheduled run per this many minutes")
    switch = p.add_mutually_exclusive_group()
    switch.add_argument("--on", dest="schedule_on", action="store_true", default=None,
                        help="schedule: switch it on")
    switch.add_argument("--off", dest="schedule_on", action="store_false",
                        help="schedule: switch it off")
    p.add_argument("--json", action="store_true")


def _score(metrics: dict, task: str) -> str:
    entry = (metrics.get("tasks") or {}).get(task) or {}
    for kind in ("segm", "bbox"):
        if isinstance(entry.get(kind), dict):
            return f"{task} {entry[kind].get('map', 0.0):.3f}"
    return ""


def _version_rows(ws) -> list[dict]:
    from labeller.effort import VersionEffort, effort_by_version
    from labeller.versions import list_model_versions

    efforts = effort_by_version(ws)
    return [{"name": v.name, "parent": v.parent, "status": v.status, "metrics": v.metrics,
             "reason": v.meta.get("reason"), "checkpoint": v.checkpoint,
             "created": v.created_at.isoformat(timespec="seconds"),
             "effort": efforts.get(v.name, VersionEffort()).to_json()}
            for v in list_model_versions(ws)]


def effort_text(effort: dict) -> str:
    """``actions/image 4.20 over 20 reviews``, or that no review used the version yet."""
    if not effort["reviewed_images"]:
        return "no reviews of its proposals yet"
    return (f"actions/image {effort['actions_per_image']:.2f} over "
            f"{effort['reviewed_images']} reviews")


def _print_versions(rows: list[dict]) -> None:
    if not rows:
        print("no model versions")
    for row in rows:
        tasks = row["metrics"].get("tasks") or {}
        scores = "  ".join(s for s in (_score(row["metrics"], t) for t in tasks) if s)
        print(f"{row['name']:<16} {row['status']:<10} parent={row['parent'] or '-':<12} "
              f"{effort_text(row['effort'])}  {('mask mAP50-95 ' + scores) if scores else ''}")
        if row["reason"]:
            print(f"{'':<16} {row['reason']}")


def _preannotate(ws, name: str, device: str | None) -> dict:
    from labeller.preannotate import preannotate

    return preannotate(ws, name, device=device).to_json()


def _promote(ws, args: argparse.Namespace) -> None:
    from labeller.preannotate import check_can_preannotate
    from labeller.versions import promote

    if not args.version:
        raise TeelabError("promote needs the VERSION to promote")
    if not args.no_preannotate:
        try:
            check_can_preannotate(ws, args.version)
        except TeelabError as exc:
            raise TeelabError(f"{exc} (pass --no-preannotate to promote it anyway)") from None
    promote(ws, args.version)
    report = None if args.no_preannotate else _preannotate(ws, args.version, args.device)
    if args.json:
        print(json.dumps({"active": args.version, "preannotate": report,
                          "versions": _version_rows(ws)}, indent=2))
    else:
        print(f"{args.version} is the active model version")
        if report:
            print(f"pre-annotated {report['stored']} unreviewed images with it "
                  f"({len(report['skipped'])} skipped)")


def run(args: argparse.Namespace) -> int:
    from labeller.opening import open_workspace
    from labeller.versions import active_model_version
    from labeller.workspace import Workspace

    # Only the actions that write proposals need the store's upkeep; listing just opens.
    opener = open_workspace if args.action in ("promote", "preannotate") else Workspace.open
    with opener(args.workspace, args.db) as ws:
        if args.action == "promote":
            _promote(ws, args)
        elif args.action == "preannotate":
            name = args.version or getattr(active_model_version(ws), "name", None)
            if name is None:
                raise TeelabError("no active model version; name the VERSION to use")
            report = _preannotate(ws, name, args.device)
            print(json.dumps(report) if args.json else
                  f"pre-annotated {report['stored']} images with {name} "
                  f"({report['unchanged']} had its proposals, {len(report['skipped'])} skipped)")
        elif args.action == "runs":
            _runs(ws, args.json)
        elif args.action == "schedule":
            _schedule(ws, args)
        else:
            rows = _version_rows(ws)
            if args.json:
                print(json.dumps({"versions": rows}, indent=2))
            else:
                _print_versions(rows)
    return 0


def _runs(ws, as_json: bool) -> None:
    from app.retrain import run_status
    from labeller.training_runs import list_runs

    run_status(ws)  # marks runs whose process died as failed first
    items = list_runs(ws)
    if as_json:
        print(json.dumps({"runs": [r.to_json() for r in items]}, indent=2))
        return
    if not items:
        print("no training runs")
    for item in items:
        progress = item.progress
        where = (f"epoch {progress.get('epoch', 0)}/{progress.get('epochs', '?')}"
                 if item.is_open and progress.get("phase") == "training"
                 else progress.get("phase", ""))
        print(f"run {item.id:<4} {item.status:<9} {item.base_version or '-'} -> "
              f"{item.result_version or '-'}  {where}")
        if item.error or progress.get("reason"):
            print(f"         {item.error or progress.get('reason')}")


def _schedule(ws, args: argparse.Namespace) -> None:
    from labeller.retrain.settings import load_settings, save_settings, schedule_state

    settings = load_settings(ws)
    if args.every is not None:
        settings.every_reviews = args.every
    if args.interval is not None:
        settings.min_interval_min = float(args.interval)
    if args.schedule_on is not None:
        settings.schedule = args.schedule_on
    if args.every is not None or args.interval is not None or args.schedule_on is not None:
        save_settings(ws, settings)
    state = schedule_state(ws, settings)
    if args.json:
        print(json.dumps({"schedule": settings.schedule, "every_reviews": settings.every_reviews,
                          "min_interval_min": settings.min_interval_min,
                          "state": state.to_json()}))
    else:
        print(f"schedule {'on' if settings.schedule else 'off'}: retrain after "
              f"{settings.every_reviews} newly reviewed images, at most every "
              f"{settings.min_interval_min:g} minutes; now: {state.reason}")
