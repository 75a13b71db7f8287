"""Resumable training state without pickle: tensors in safetensors, scalars in JSON.

``NAME.safetensors`` holds the optimiser's tensors (``optim/<param index>.<slot>``) and,
when given, the raw (not averaged) model weights (``model/<name>``); ``NAME.json`` holds
the optimiser's scalars and param groups and the caller's ``extra`` dict. The saved
checkpoints hold the EMA weights; resuming from the raw ones continues the very run.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from common.files import atomic_path
from model.checkpoint import checkpoint_paths

_OPTIM, _MODEL = "optim/", "model/"


def save_optimizer(optimizer: torch.optim.Optimizer, path: Path, extra: dict,
                   model: nn.Module | None = None) -> None:
    """Writes ``path.safetensors`` and ``path.json`` atomically (temporary name, then rename)."""
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict] = {}
    for index, slots in state["state"].items():
        for key, value in slots.items():
            if torch.is_tensor(value):
                tensors[f"{_OPTIM}{index}.{key}"] = value.detach().contiguous().cpu()
            else:
                scalars.setdefault(str(index), {})[key] = value
    if model is not None:
        for name, value in model.state_dict().items():
            tensors[_MODEL + name] = value.detach().contiguous().cpu().clone()
    groups = [{k: v for k, v in group.items() if k != "params"} | {"params": group["params"]}
              for group in state["param_groups"]]
    tensors_path, json_path = checkpoint_paths(path)
    # The inner block ends first: the tensors are in place before the JSON that names them.
    with atomic_path(json_path) as tmp_json, atomic_path(tensors_path) as tmp_tensors:
        save_file(tensors, str(tmp_tensors))
        tmp_json.write_text(json.dumps({"scalars": scalars, "param_groups": groups, "extra": extra}))


def load_optimizer(optimizer: torch.optim.Optimizer, path: Path,
                   model: nn.Module | None = None) -> dict:
    """Restores what :func:`save_optimizer` wrote (and the raw weights into ``model`` when
    both are there); returns its ``extra`` dict."""
    tensors_path, json_path = checkpoint_paths(path)
    meta = json.loads(json_path.read_text())
    tensors = load_file(str(tensors_path))
    state: dict[int, dict] = {}
    weights = {}
    for name, value in tensors.items():
        if name.startswith(_MODEL):
            weights[name[len(_MODEL):]] = value
            continue
        index, key = name.removeprefix(_OPTIM).split(".", 1)
        state.setdefault(int(index), {})[key] = value
    for index, slots in meta["scalars"].items():
        state.setdefault(int(index), {}).update(slots)
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    if model is not None and weights:
        model.load_state_dict(weights)
    return meta["extra"]


def saved_epoch(path: Path) -> int:
    """The 0-based epoch that the state at ``path`` finished (-1 when there is none)."""
    json_path = checkpoint_paths(path)[1]
    if not json_path.is_file():
        return -1
    return int(json.loads(json_path.read_text()).get("extra", {}).get("epoch", -1))
