import torch

from model.train.assigner import TaskAlignedAssigner


def _scores(rows: list[list[float]]) -> torch.Tensor:
    return torch.tensor(rows)[None]


def test_topk_of_candidates_inside_the_box_and_normalised_scores():
    # Anchors 0..2 lie inside the gt box (0, 0, 6, 2); anchor 3 lies outside.
    points = torch.tensor([[1.0, 1.0], [3.0, 1.0], [5.0, 1.0], [9.0, 9.0]])
    gt = torch.tensor([[[0.0, 0.0, 6.0, 2.0]]])
    pred_boxes = torch.tensor([[[0.0, 0.0, 6.0, 2.0],    # IoU 1
                                [0.0, 0.0, 6.0, 1.0],    # IoU 0.5
                                [0.0, 0.0, 3.0, 2.0],    # IoU 0.5
                                [0.0, 0.0, 6.0, 2.0]]])  # IoU 1, but its centre is outside
    scores = _scores([[0.0, 0.25], [0.0, 0.64], [0.0, 0.16], [0.0, 0.9]])
    # alignment = sqrt(score) * IoU^6: 0.5, 0.8/64, 0.4/64, (not a candidate)
    result = TaskAlignedAssigner(num_classes=2, topk=2)(
        scores, pred_boxes, points, torch.tensor([[1]]), gt, torch.tensor([[True]]))
    assert result.foreground.tolist() == [[True, True, False, False]]
    assert result.labels[0, :2].tolist() == [1, 1]
    assert torch.allclose(result.boxes[0, 1], gt[0, 0])
    # Best positive gets the best IoU (1.0); the other its alignment relative to the best.
    expected = torch.tensor([[0.0, 1.0], [0.0, 0.0125 / 0.5], [0.0, 0.0], [0.0, 0.0]])
    assert torch.allclose(result.scores[0], expected, atol=1e-5)


def test_anchor_claimed_by_two_boxes_goes_to_higher_iou_not_higher_alignment():
    gts = torch.tensor([[[0.0, 0.0, 4.0, 4.0], [2.0, 0.0, 6.0, 4.0]]])
    points = torch.tensor([[3.0, 2.0], [0.5, 2.0]])  # anchor 0 is inside both boxes
    pred_boxes = torch.tensor([[[2.0, 0.0, 5.0, 4.0],   # IoU 0.4 with gt 0, 0.75 with gt 1
                                [0.0, 0.0, 4.0, 4.0]]])
    # Class 0 belongs to gt 0, class 1 to gt 1. Anchor 0's alignment favours gt 0:
    # sqrt(0.9) * 0.4^6 = 0.0039 > sqrt(1e-4) * 0.75^6 = 0.0018.
    scores = _scores([[0.9, 1e-4], [0.5, 0.5]])
    result = TaskAlignedAssigner(num_classes=2, topk=10)(
        scores, pred_boxes, points, torch.tensor([[0, 1]]), gts, torch.tensor([[True, True]]))
    assert result.foreground.tolist() == [[True, True]]
    assert result.gt_index.tolist() == [[1, 0]]
    assert result.labels.tolist() == [[1, 0]]
    assert torch.allclose(result.boxes[0, 0], gts[0, 1])


def test_topk_limits_positives_to_the_best_aligned():
    xs = torch.arange(20, dtype=torch.float32) + 0.5
    points = torch.stack((xs, torch.full_like(xs, 0.5)), dim=1)
    gt = torch.tensor([[[0.0, 0.0, 20.0, 1.0]]])
    pred_boxes = gt.expand(1, 20, 4).clone()
    score = torch.linspace(0.1, 0.9, 20)[torch.randperm(20, generator=torch.Generator().manual_seed(0))]
    result = TaskAlignedAssigner(num_classes=1, topk=10)(
        score[None, :, None], pred_boxes, points, torch.tensor([[0]]), gt, torch.tensor([[True]]))
    chosen = result.foreground[0].nonzero().squeeze(1)
    assert set(chosen.tolist()) == set(score.topk(10).indices.tolist())
    assert torch.isclose(result.scores[0].max(), torch.tensor(1.0), atol=1e-5)


def test_padding_and_empty_images_assign_nothing():
    points = torch.tensor([[1.0, 1.0], [3.0, 3.0]])
    pred_boxes = torch.tensor([[[0.0, 0.0, 2.0, 2.0], [2.0, 2.0, 4.0, 4.0]]] * 2)
    scores = torch.full((2, 2, 3), 0.5)
    gts = torch.tensor([[[0.0, 0.0, 2.0, 2.0]], [[0.0, 0.0, 4.0, 4.0]]])
    valid = torch.tensor([[True], [False]])  # image 1 holds only padding
    result = TaskAlignedAssigner(num_classes=3)(scores, pred_boxes, points,
                                                torch.tensor([[2], [0]]), gts, valid)
    assert result.foreground.tolist() == [[True, False], [False, False]]
    assert result.scores[1].abs().sum() == 0 and result.scores[0, 0, 2] > 0

    empty = TaskAlignedAssigner(num_classes=3)(scores, pred_boxes, points,
                                               torch.zeros(2, 0, dtype=torch.long),
                                               torch.zeros(2, 0, 4), torch.zeros(2, 0, dtype=torch.bool))
    assert not empty.foreground.any() and empty.scores.shape == (2, 2, 3)
