"""Scoring a model: COCO mAP per task, occlusion buckets, speed (Table III) and FLOPs."""
