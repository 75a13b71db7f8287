"""Seed our backbone and necks from an official YOLOv8 checkpoint (``yolov8n-seg.pt`` ...).

Those files are ``torch.save`` zip archives whose ``data.pkl`` pickles whole ``nn.Module``
objects. They are read here with a restricted unpickler that runs no code from the file:

- the only callables a file may name are torch's tensor-rebuild helpers, its storage
  types and dtypes, ``collections.OrderedDict``, ``set``/``frozenset``,
  ``copyreg._reconstructor`` and latin-1 ``_codecs.encode``, each answered by an inert
  stand-in written here;
- classes under ``torch.nn.modules.*`` and ``ultralytics.*`` become :class:`Placeholder`
  objects that only record their pickled state; nothing is imported;
- anything else (``os.system``, ``builtins.eval``, ``subprocess.Popen`` ...) is refused
  with a :class:`TeelabError` that names it.

Key mapping by layer index (inside a layer the names are the same on both sides)::

    model.0 .. model.9      backbone.{stem, down_p2, stage_p2, down_p3, stage_p3,
                                      down_p4, stage_p4, down_p5, stage_p5, sppf}
    model.12,15,16,18,19,21 tasks.<task>.neck.{top_down_p4, top_down_p3, down_p3,
                                               bottom_up_p4, down_p4, bottom_up_p5}
    model.22.cv2 / cv3      tasks.<task>.head.box / cls
    model.22.cv4            tasks.<task>.head.coef (segment) or .kpt (pose)
    model.22.proto / dfl    tasks.<task>.head.proto / dfl

Every task's neck gets the official neck; head tensors are copied where their shapes fit.
"""

from __future__ import annotations

import _compat_pickle
import collections
import io
import pickle
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import torch

from common.errors import TeelabError
from model.net.backbone import BACKBONE_LAYERS
from model.net.build import build_model
from model.net.heads import EXTRA_HEAD_KEY, HEAD_KEYS
from model.net.multitask import MultiTaskModel
from model.net.neck import NECK_LAYERS
from model.net.tasks import TaskSpec

_STORAGE_DTYPES = {
    "DoubleStorage": torch.float64, "FloatStorage": torch.float32,
    "HalfStorage": torch.float16, "BFloat16Storage": torch.bfloat16,
    "LongStorage": torch.int64, "IntStorage": torch.int32, "ShortStorage": torch.int16,
    "CharStorage": torch.int8, "ByteStorage": torch.uint8, "BoolStorage": torch.bool,
    "UntypedStorage": torch.uint8,
}
_DTYPES = {name: getattr(torch, name) for name in (
    "float64", "float32", "float16", "bfloat16", "int64", "int32", "int16", "int8",
    "uint8", "bool")}
# Plain data some checkpoints carry beside the weights (dates, paths, numpy scalars):
# recorded as inert values, never constructed.
_INERT_DATA = {
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "dtype"), ("numpy", "ndarray"), ("datetime", "datetime"), ("datetime", "date"),
    ("pathlib", "PosixPath"), ("pathlib", "WindowsPath"), ("types", "SimpleNamespace"),
    ("argparse", "Namespace"),
}
# yolov8x-seg.pt is 140 MB with a data.pkl under 1 MB: bounds far above any real file.
MAX_PICKLE_BYTES = 64 * 2**20
MAX_ARCHIVE_BYTES = 1024 * 2**20
_PLACEHOLDER_MODULES = ("torch.nn.modules.", "ultralytics.")
_WIDTH_TO_SCALE = {16: "n", 32: "s", 48: "m", 64: "l", 80: "x"}
_MODEL_CLASS_TYPES = {"SegmentationModel": "segment", "DetectionModel": "detect",
                      "PoseModel": "pose"}


class Placeholder:
    """Stands in for a pickled class; keeps the state the file gave it, runs nothing."""

    pickled_class = "?"

    def __new__(cls, *args, **kwargs):
        instance = object.__new__(cls)
        instance.__dict__["_args"] = args
        return instance

    def __init__(self, *args, **kwargs) -> None:
        pass

    def __setstate__(self, state) -> None:
        if isinstance(state, tuple) and len(state) == 2:
            state, slots = state
            if isinstance(slots, dict):
                self.__dict__.update(slots)
        if isinstance(state, dict):
            self.__dict__.update(state)
        elif state is not None:
            self.__dict__["_state"] = state

    def __setitem__(self, key, value) -> None:
        self.__dict__.setdefault("_items", {})[key] = value

    def append(self, value) -> None:
        self.__dict__.setdefault("_list", []).append(value)

    def extend(self, values) -> None:
        self.__dict__.setdefault("_list", []).extend(values)


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickles ``data.pkl`` of a torch zip archive with the allow-list above."""

    def __init__(self, data: bytes, archive: zipfile.ZipFile, prefix: str) -> None:
        super().__init__(io.BytesIO(data))
        self.archive, self.prefix = archive, prefix
        self.storages: dict[str, torch.Tensor] = {}
        self.placeholders: dict[tuple[str, str], type] = {}

    def find_class(self, module: str, name: str):
        # Protocol-2 pickles spell Python 2 names (``__builtin__.set``); read them as 3's.
        module, name = _compat_pickle.NAME_MAPPING.get((module, name), (module, name))
        module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if module == "builtins" and name in ("set", "frozenset"):
            return {"set": set, "frozenset": frozenset}[name]
        if module == "torch._utils" and name in ("_rebuild_tensor", "_rebuild_tensor_v2"):
            return self.rebuild_tensor
        if module == "torch._utils" and name in ("_rebuild_parameter",
                                                 "_rebuild_parameter_with_state"):
            return self.rebuild_parameter
        if (module, name) == ("copyreg", "_reconstructor"):
            return self.reconstruct
        if (module, name) == ("_codecs", "encode"):
            return self.latin1_bytes
        if module == "torch" and name in _STORAGE_DTYPES:
            return ("storage", _STORAGE_DTYPES[name])
        if module == "torch" and name in _DTYPES:
            return _DTYPES[name]
        if module == "torch" and name == "Size":
            return tuple
        if (module, name) in _INERT_DATA:
            return self.inert
        if module.startswith(_PLACEHOLDER_MODULES) and name[:1].isupper() and name.isidentifier():
            return self.placeholder(module, name)
        raise TeelabError(f"refused to load: the checkpoint asks for {module}.{name}, which "
                          "the restricted unpickler does not allow (it runs no code from files)")

    def placeholder(self, module: str, name: str) -> type:
        key = (module, name)
        if key not in self.placeholders:
            self.placeholders[key] = type(name, (Placeholder,),
                                          {"pickled_class": f"{module}.{name}"})
        return self.placeholders[key]

    def persistent_load(self, saved_id):
        if not (isinstance(saved_id, tuple) and len(saved_id) == 5 and saved_id[0] == "storage"):
            raise TeelabError(f"refused to load: unknown persistent id {saved_id!r:.80}")
        _, kind, key, _location, _numel = saved_id
        if not (isinstance(kind, tuple) and kind[0] == "storage"):
            raise TeelabError("refused to load: a storage of unknown type")
        key = str(key)
        if key not in self.storages:
            try:
                raw = self.archive.read(f"{self.prefix}/data/{key}")
            except KeyError:
                raise TeelabError(f"checkpoint is missing storage {key}") from None
            if len(raw) % kind[1].itemsize:
                raise TeelabError(f"damaged checkpoint (storage {key} is not a whole number "
                                  "of elements)")
            self.storages[key] = torch.frombuffer(bytearray(raw), dtype=kind[1]) if raw \
                else torch.empty(0, dtype=kind[1])
        return self.storages[key]

    def rebuild_tensor(self, storage, offset, size, stride, *_ignored) -> torch.Tensor:
        if not (isinstance(storage, torch.Tensor) and _whole(offset)
                and isinstance(size, tuple | list) and isinstance(stride, tuple | list)
                and len(size) == len(stride) and all(map(_whole, (*size, *stride)))):
            raise TeelabError("refused to load: a tensor with a malformed size or stride")
        # The last element a view reaches must lie inside its storage, or as_strided would
        # read past it (torch refuses with an error deep in its C++).
        reach = offset + sum((n - 1) * st for n, st in zip(size, stride, strict=True))
        if any(n == 0 for n in size):
            reach = offset - 1
        if reach >= storage.numel():
            raise TeelabError(f"damaged checkpoint (a {list(size)} tensor runs past the end "
                              f"of its storage of {storage.numel()} elements)")
        return torch.as_strided(storage, tuple(size), tuple(stride), int(offset))

    def rebuild_parameter(self, data, *_ignored) -> torch.Tensor:
        return data

    def reconstruct(self, cls, base, state=None):
        if not (isinstance(cls, type) and issubclass(cls, Placeholder)):
            raise TeelabError(f"refused to load: copyreg._reconstructor of {cls!r:.60}")
        return cls.__new__(cls)

    def latin1_bytes(self, text, encoding="latin1") -> bytes:
        """How protocol 2 spells a bytes object; no other codec is looked up."""
        if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
            raise TeelabError(f"refused to load: _codecs.encode with {encoding!r:.20}")
        return text.encode("latin-1")

    def inert(self, *args, **kwargs) -> Placeholder:
        return self.placeholder("inert", "Data")(*args)


def read_torch_zip(path: str | Path):
    """The object a ``torch.save`` zip archive holds, built by :class:`RestrictedUnpickler`."""
    path = Path(path)
    if not path.is_file():
        raise TeelabError(f"checkpoint {path} not found")
    if not zipfile.is_zipfile(path):
        raise TeelabError(f"{path}: not a zip-format torch checkpoint (the legacy format is "
                          "not supported)")
    with zipfile.ZipFile(path) as archive:
        pickles = [n for n in archive.namelist() if n.endswith("/data.pkl")]
        if len(pickles) != 1:
            raise TeelabError(f"{path}: not a torch checkpoint (no single data.pkl)")
        _check_sizes(archive, pickles[0], path)
        prefix = pickles[0][: -len("/data.pkl")]
        byteorder = f"{prefix}/byteorder"
        if byteorder in archive.namelist() and archive.read(byteorder).strip() != b"little":
            raise TeelabError(f"{path}: big-endian checkpoints are not supported")
        try:
            return RestrictedUnpickler(archive.read(pickles[0]), archive, prefix).load()
        except TeelabError as exc:
            raise TeelabError(f"{path}: {exc}") from None
        except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
                KeyError, IndexError, RuntimeError, OverflowError, RecursionError,
                zipfile.BadZipFile, zlib.error) as exc:
            raise TeelabError(f"{path}: damaged checkpoint ({exc})") from None


def _whole(value) -> bool:
    return type(value) is int and value >= 0


def _check_sizes(archive: zipfile.ZipFile, pickle_name: str, path: Path) -> None:
    """Refuses an archive that would decompress to more than the largest official
    checkpoint could, before a byte is decompressed. zipfile never returns more than an
    entry's declared size, so the declared sizes bound what reading costs."""
    sizes = {info.filename: info.file_size for info in archive.infolist()}
    if sizes[pickle_name] > MAX_PICKLE_BYTES:
        raise TeelabError(f"{path}: refused to load: data.pkl unpacks to "
                          f"{sizes[pickle_name] / 2**20:.0f} MiB (at most "
                          f"{MAX_PICKLE_BYTES // 2**20} MiB)")
    total = sum(sizes.values())
    if total > MAX_ARCHIVE_BYTES:
        raise TeelabError(f"{path}: refused to load: unpacks to {total / 2**20:.0f} MiB "
                          f"(at most {MAX_ARCHIVE_BYTES // 2**20} MiB)")


@dataclass
class OfficialWeights:
    """Tensors of an official checkpoint by their ``model.<i>...`` names, and its task."""

    state: dict[str, torch.Tensor]
    task_type: str
    names: tuple[str, ...]
    kpt_shape: tuple[int, int] | None = None
    skipped: list[str] = field(default_factory=list)

    @property
    def scale(self) -> str:
        width = self.state["model.0.conv.weight"].shape[0]
        if width not in _WIDTH_TO_SCALE:
            raise TeelabError(f"unknown YOLOv8 scale: first layer has {width} channels")
        return _WIDTH_TO_SCALE[width]


def module_tensors(node, prefix: str = "") -> dict[str, torch.Tensor]:
    """``name -> tensor`` over a placeholder module tree, like ``state_dict()``."""
    found: dict[str, torch.Tensor] = {}
    attrs = getattr(node, "__dict__", {})
    for table in ("_parameters", "_buffers"):
        for name, value in (attrs.get(table) or {}).items():
            if isinstance(value, torch.Tensor):
                found[prefix + name] = value
    for name, child in (attrs.get("_modules") or {}).items():
        if child is not None:
            found.update(module_tensors(child, f"{prefix}{name}."))
    return found


def read_ultralytics(path: str | Path) -> OfficialWeights:
    checkpoint = read_torch_zip(path)
    root = checkpoint
    if isinstance(checkpoint, dict):
        root = checkpoint.get("ema") or checkpoint.get("model")
    if not isinstance(root, Placeholder):
        raise TeelabError(f"{path}: no pickled YOLOv8 model inside")
    state = module_tensors(root)
    if "model.0.conv.weight" not in state:
        raise TeelabError(f"{path}: not a YOLOv8 model (no model.0.conv.weight)")
    head = root.__dict__.get("_modules", {}).get("model")
    head = getattr(head, "__dict__", {}).get("_modules", {}).get("22")
    head_class = type(head).pickled_class.rsplit(".", 1)[-1] if head is not None else ""
    task_type = {"Segment": "segment", "Pose": "pose", "Detect": "detect"}.get(
        head_class, _MODEL_CLASS_TYPES.get(type(root).__name__, "detect"))
    names = root.__dict__.get("names") or {}
    count = int(getattr(head, "nc", 0) or len(names) or 80) if head is not None else len(names)
    if isinstance(names, dict):
        names = tuple(str(names.get(i, f"class{i}")) for i in range(count))
    kpt = getattr(head, "kpt_shape", None) if task_type == "pose" else None
    return OfficialWeights(state, task_type, tuple(names) or tuple(f"class{i}" for i in range(80)),
                           tuple(kpt) if kpt else None)


def official_to_ours(key: str, tasks: dict[str, TaskSpec]) -> list[str]:
    """Where an official ``model.<i>.<rest>`` tensor goes in our model (maybe nowhere)."""
    parts = key.split(".", 2)
    if len(parts) < 3 or parts[0] != "model" or not parts[1].isdigit():
        return []
    index, rest = int(parts[1]), parts[2]
    if index in BACKBONE_LAYERS:
        return [f"backbone.{BACKBONE_LAYERS[index]}.{rest}"]
    if index in NECK_LAYERS:
        return [f"tasks.{name}.neck.{NECK_LAYERS[index]}.{rest}" for name in tasks]
    if index == 22:
        first, _, tail = rest.partition(".")
        targets = []
        for name, spec in tasks.items():
            mapped = EXTRA_HEAD_KEY.get(spec.type) if first == "cv4" else HEAD_KEYS.get(first)
            if mapped:
                targets.append(f"tasks.{name}.head.{mapped}.{tail}")
        return targets
    return []


def apply_official(model: MultiTaskModel, weights: OfficialWeights) -> list[str]:
    """Copies the official tensors into ``model``; returns our names that stayed fresh.

    The backbone and every neck must be fully covered with matching shapes (else a
    TeelabError names what is wrong); head tensors are copied where shapes agree.
    """
    ours = model.state_dict()
    filled, problems = set(), []
    with torch.no_grad():
        for key, tensor in weights.state.items():
            for target in official_to_ours(key, model.specs):
                if target not in ours:
                    if ".head." not in target:
                        problems.append(f"{key} -> {target} (no such tensor)")
                    continue
                if ours[target].shape != tensor.shape:
                    if ".head." not in target:
                        problems.append(f"{key} {tuple(tensor.shape)} -> {target} "
                                        f"{tuple(ours[target].shape)}")
                    continue
                ours[target].copy_(tensor)
                filled.add(target)
    needed = [k for k in ours if (k.startswith("backbone.") or ".neck." in k) and k not in filled]
    if needed:
        problems.append(f"not in the checkpoint: {', '.join(needed[:5])}")
    if problems:
        raise TeelabError(f"official weights do not fit: {'; '.join(problems[:5])}")
    return [k for k in ours if k not in filled]


def is_ultralytics_checkpoint(path: str | Path) -> bool:
    return Path(path).suffix in (".pt", ".pth")


def load_ultralytics(path: str | Path, specs: list[TaskSpec] | None = None,
                     head: str = "yolov8") -> MultiTaskModel:
    """A model of the checkpoint's scale seeded from it.

    Without ``specs`` the model has the checkpoint's own task, named ``coco``, with its
    class names, and reproduces it; with ``specs`` every task gets the official backbone
    and neck, and the head tensors whose shapes fit.
    """
    weights = read_ultralytics(path)
    if specs is None:
        specs = [TaskSpec("coco", weights.task_type, weights.names, weights.kpt_shape)]
    model = build_model(specs, weights.scale, head)
    weights.skipped = apply_official(model, weights)
    return model.eval()
