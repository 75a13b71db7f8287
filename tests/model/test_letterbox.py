import numpy as np
import torch

from model.data.letterbox import (
    PAD_VALUE,
    boxes_to_original,
    letterbox,
    letterbox_bgr,
    points_to_original,
)


def test_wide_image_is_scaled_and_padded_evenly():
    image = np.zeros((50, 200, 3), dtype=np.uint8)
    image[:, :, 2] = 255  # red in BGR
    canvas, ratio, pad = letterbox_bgr(image, 64)
    assert canvas.shape == (64, 64, 3) and ratio == 64 / 200
    assert pad == (0, 24)  # 16 rows of image, 48 of pad split 24 / 24
    assert (canvas[:24] == PAD_VALUE).all() and (canvas[40:] == PAD_VALUE).all()
    assert (canvas[24:40, :, 2] == 255).all()

    tensor_ready, ratio2, pad2 = letterbox(image, 64)
    assert tensor_ready.shape == (3, 64, 64) and tensor_ready.dtype == np.float32
    assert (ratio2, pad2) == (ratio, pad)
    assert tensor_ready[0, 30, 5] == 1.0 and tensor_ready[2, 30, 5] == 0.0  # RGB order
    assert np.isclose(tensor_ready[1, 0, 0], PAD_VALUE / 255)


def test_odd_padding_puts_the_extra_pixel_right():
    canvas, ratio, pad = letterbox_bgr(np.zeros((64, 61, 3), dtype=np.uint8), 64)
    assert ratio == 1.0 and pad == (1, 0)
    assert (canvas[:, 0] == PAD_VALUE).all() and (canvas[:, -2:] == PAD_VALUE).all()
    assert (canvas[:, 1:62] == 0).all()


def test_a_marked_pixel_maps_back_to_where_it_was():
    image = np.zeros((300, 100, 3), dtype=np.uint8)
    image[150:170, 40:60] = 255
    canvas, ratio, pad = letterbox_bgr(image, 96)
    ys, xs = np.nonzero(canvas[:, :, 0] > 127)
    box = torch.tensor([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], dtype=torch.float32)
    back = boxes_to_original(box, ratio, pad, (300, 100))[0].tolist()
    assert np.allclose(back, [40, 150, 60, 170], atol=1 / ratio)
    assert torch.allclose(points_to_original(torch.tensor([[pad[0] + 0.0, pad[1] + 48.0]]), ratio, pad),
                          torch.tensor([[0.0, 150.0]]))


def test_boxes_are_clipped_to_the_original():
    boxes = torch.tensor([[-5.0, -5.0, 200.0, 200.0]])
    assert boxes_to_original(boxes, 0.5, (2, 0), (100, 60)).tolist() == [[0.0, 0.0, 60.0, 100.0]]
