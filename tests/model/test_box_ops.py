import math

import torch

from model.net.box_ops import bbox_iou, box_interior, crop_mask, pairwise_iou
from model.train.loss import bbox_ciou, decode_distances, dfl_loss


def test_ciou_of_identical_boxes_is_one():
    box = torch.tensor([[1.0, 2.0, 5.0, 9.0]])
    assert torch.allclose(bbox_ciou(box, box), torch.tensor([1.0]), atol=1e-6)


def test_ciou_same_aspect_shifted_box():
    # IoU 2/6; centres 1 apart; enclosing box 3 x 2, diagonal^2 = 13; same aspect -> v = 0.
    ciou = bbox_ciou(torch.tensor([0.0, 0.0, 2.0, 2.0]), torch.tensor([1.0, 0.0, 3.0, 2.0]))
    assert math.isclose(ciou.item(), 1 / 3 - 1 / 13, abs_tol=1e-6)


def test_ciou_with_aspect_penalty():
    # IoU 4/8; centres 1 apart; enclosing 4 x 2 (diag^2 20); v from atan(2) vs atan(1).
    ciou = bbox_ciou(torch.tensor([0.0, 0.0, 2.0, 2.0]), torch.tensor([0.0, 0.0, 4.0, 2.0]))
    v = 4 / math.pi**2 * (math.atan(2.0) - math.atan(1.0)) ** 2
    alpha = v / (1 - 0.5 + v)
    assert math.isclose(ciou.item(), 0.5 - 1 / 20 - alpha * v, abs_tol=1e-6)


def test_ciou_of_disjoint_boxes_is_negative_and_has_gradient():
    pred = torch.tensor([[0.0, 0.0, 1.0, 1.0]], requires_grad=True)
    ciou = bbox_ciou(pred, torch.tensor([[3.0, 0.0, 4.0, 1.0]]))
    # IoU 0, centre distance 3, enclosing 4 x 1.
    assert math.isclose(ciou.item(), -9 / 17, abs_tol=1e-6)
    (1 - ciou).sum().backward()
    assert pred.grad[0, 2] < 0  # growing the box to the right raises the CIoU


def test_iou_and_pairwise_iou():
    a = torch.tensor([[0.0, 0.0, 2.0, 2.0], [10.0, 10.0, 11.0, 11.0]])
    b = torch.tensor([[1.0, 1.0, 3.0, 3.0]])
    assert math.isclose(bbox_iou(a[0], b[0]).item(), 1 / 7, abs_tol=1e-6)
    matrix = pairwise_iou(a, b)
    assert matrix.shape == (2, 1) and matrix[1, 0].item() == 0.0


def test_dfl_uniform_logits_cost_log_of_bins():
    loss = dfl_loss(torch.zeros(2, 64), torch.tensor([[0.0, 3.5, 7.2, 14.0]] * 2))
    assert torch.allclose(loss, torch.full((2,), math.log(16)), atol=1e-6)


def test_dfl_hand_computed_mixture():
    # Side 0 targets 2.3: 0.7 * CE(bin 2) + 0.3 * CE(bin 3). Probabilities 0.5 and 0.25.
    probs = torch.full((16,), 0.25 / 14)
    probs[2], probs[3] = 0.5, 0.25
    logits = probs.log().repeat(4)[None]
    loss = dfl_loss(logits, torch.tensor([[2.3, 2.0, 3.0, 2.3]]))
    side_23 = -(0.7 * math.log(0.5) + 0.3 * math.log(0.25))
    expected = (side_23 + -math.log(0.5) + -math.log(0.25) + side_23) / 4
    assert math.isclose(loss.item(), expected, rel_tol=1e-5)


def test_dfl_clamps_targets_beyond_last_bin():
    probs = torch.full((16,), 0.01 / 14)
    probs[14], probs[15] = 0.01, 0.98
    far = dfl_loss(probs.log().repeat(4)[None], torch.full((1, 4), 40.0))
    assert math.isclose(far.item(), -(0.01 * math.log(0.01) + 0.99 * math.log(0.98)), rel_tol=1e-4)


def test_decode_distances_is_the_expected_bin():
    logits = torch.full((1, 64), -1e4)
    logits[0, 3] = 0.0                        # side 0: all mass on bin 3
    logits[0, 16 + 5] = logits[0, 16 + 6] = 0  # side 1: half on 5, half on 6
    logits[0, 32:48] = 0.0                    # side 2: uniform -> 7.5
    logits[0, 48 + 15] = 0.0                  # side 3: bin 15
    assert torch.allclose(decode_distances(logits), torch.tensor([[3.0, 5.5, 7.5, 15.0]]))


def test_box_interior_uses_pixel_centres():
    inside = box_interior(torch.tensor([[0.5, 1.0, 2.6, 1.6]]), 3, 4)
    assert inside[0].nonzero().tolist() == [[1, 0], [1, 1], [1, 2]]
    assert crop_mask(torch.ones(1, 3, 4), torch.tensor([[0.0, 0.0, 1.0, 3.0]])).sum() == 3
