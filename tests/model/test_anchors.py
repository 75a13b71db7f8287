import torch

from model.net.anchors import bbox2dist, dist2bbox, make_anchors


def test_anchor_centres_and_strides():
    points, stride = make_anchors([(2, 3), (1, 1)], strides=(8, 16))
    assert points.shape == (7, 2) and stride.shape == (7, 1)
    assert points[:3].tolist() == [[0.5, 0.5], [1.5, 0.5], [2.5, 0.5]]
    assert points[3].tolist() == [0.5, 1.5]
    assert stride[:6].unique().tolist() == [8.0] and stride[6].item() == 16.0


def test_distance_round_trip():
    points = torch.tensor([[5.0, 5.0]])
    boxes = torch.tensor([[2.0, 3.0, 9.0, 6.0]])
    distance = bbox2dist(points, boxes, reg_max=16)
    assert distance.tolist() == [[3.0, 2.0, 4.0, 1.0]]
    assert torch.equal(dist2bbox(distance, points), boxes)


def test_distances_are_clipped_into_dfl_range():
    distance = bbox2dist(torch.tensor([[0.0, 0.0]]), torch.tensor([[-40.0, 0.0, 1.0, 1.0]]), 16)
    assert distance[0, 0].item() < 15.0
