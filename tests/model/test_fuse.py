"""Batch norm folded into convolutions: same outputs, fewer ops, the original untouched."""

import pytest
import torch
from torch import nn

from model.net.build import build_model
from model.net.fuse import fold_batch_norms, inference_model
from model.net.tasks import TaskSpec
from model.predictor import Predictor

IMGSZ = 128
SPECS = [TaskSpec("state", "segment", tuple("abcdefg")), TaskSpec("layer", "detect", ("top", "occ")),
         TaskSpec("grasp", "pose", ("g",), kpt_shape=(2, 3))]


def _model_with_trained_statistics(head: str) -> nn.Module:
    """A model whose batch norms are far from identity, as after training."""
    torch.manual_seed(0)
    model = build_model(SPECS, "n", head)
    generator = torch.Generator().manual_seed(1)
    for module in model.modules():
        if isinstance(module, nn.BatchNorm2d):
            n = module.num_features
            module.running_mean.copy_(torch.rand(n, generator=generator) - 0.5)
            module.running_var.copy_(torch.rand(n, generator=generator) * 1.5 + 0.5)
            module.weight.data.copy_(torch.rand(n, generator=generator) + 0.5)
            module.bias.data.copy_(torch.rand(n, generator=generator) * 0.4 - 0.2)
    return model.eval()


@pytest.mark.parametrize("head", ["yolov8", "hyctas"])
def test_folded_outputs_equal_unfolded_within_1e_4(head):
    model = _model_with_trained_statistics(head)
    folded = fold_batch_norms(model)
    batch_norms = sum(isinstance(m, nn.BatchNorm2d) for m in model.modules())
    left = sum(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
    # Only HyCTAS's norm after attention (one per refined level) has no conv before it.
    assert folded.folded_batch_norms == batch_norms - left
    assert left == (0 if head == "yolov8" else 3 * len(SPECS))
    images = torch.rand(2, 3, IMGSZ, IMGSZ, generator=torch.Generator().manual_seed(2))
    with torch.inference_mode():
        expected, got = model(images), folded(images)
        cl = inference_model(model, torch.device("cpu"))(images.contiguous(memory_format=torch.channels_last))
    for outputs in (got, cl):
        for task, values in expected.items():
            for key, value in values.items():
                # Boxes and keypoints are input pixels: compare them as fractions of the input.
                scale = IMGSZ if key in ("boxes", "kpts") else 1.0
                diff = ((outputs[task][key] - value) / scale).abs().max().item()
                assert diff <= 1e-4, (task, key, diff)
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())  # the original stays


def test_predictor_folds_a_copy_of_a_model_it_is_given():
    model = _model_with_trained_statistics("yolov8").train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    predictor = Predictor(model, imgsz=IMGSZ)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in predictor.model.modules())
    assert model.training  # the training loop's model keeps its mode and its weights
    after = model.state_dict()
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
