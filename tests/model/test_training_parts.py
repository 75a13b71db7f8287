import json
import time

import cv2
import pytest
import torch
from torch import nn

from model.train.curves import draw_curves
from model.train.ema import ModelEMA
from model.train.metrics_log import read_metrics
from model.train.schedule import learning_rate


def test_warmup_then_cosine_ends_at_the_floor():
    lrs = [learning_rate(s, 100, 1e-3, warmup_steps=10) for s in range(100)]
    assert lrs[0] == 1e-4 and lrs[9] == 1e-3
    assert all(a >= b for a, b in zip(lrs[10:], lrs[11:], strict=False))
    assert abs(lrs[-1] - 1e-5) < 1e-6


def test_step_schedule_drops_by_gamma_at_milestones():
    lrs = [learning_rate(s, 100, 1e-3, warmup_steps=0, schedule="step") for s in range(100)]
    assert lrs[0] == 1e-3 and abs(lrs[70] - 1e-4) < 1e-12 and abs(lrs[95] - 1e-5) < 1e-12


def test_ema_follows_the_weights():
    model = nn.Linear(2, 1, bias=False)
    ema = ModelEMA(model, decay=0.5, tau=1e-9)
    with torch.no_grad():
        model.weight.fill_(2.0)
    ema.module.weight.data.fill_(0.0)
    ema.update(model)
    assert torch.allclose(ema.module.weight, torch.full((1, 2), 1.0))


def test_curves_png_is_drawn_and_torn_lines_are_dropped(tmp_path):
    path = tmp_path / "metrics.jsonl"
    rows = [{"epoch": e, "loss": {"state": {"box": 1.0 / (e + 1)}}, "val": {"state": {"segm_map": 0.1 * e}}}
            for e in range(5)]
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n{\"epoch\": 5, \"lo")
    assert len(read_metrics(path)) == 5
    draw_curves(read_metrics(path), tmp_path / "curves.png")
    image = cv2.imread(str(tmp_path / "curves.png"))
    assert image.shape == (360, 900, 3) and (image < 250).any()


def test_curve_points_carry_their_epochs_when_validation_skips_some():
    from model.train.curves import series

    rows = [{"epoch": e, "loss": {"state": {"box": 1.0}},
             **({"val": {"state": {"segm_map": 0.1 * e}}} if e % 2 == 0 else {})}
            for e in range(1, 7)]
    losses, maps = series(rows)
    assert [epoch for epoch, _ in losses["state"]] == [1, 2, 3, 4, 5, 6]
    assert [epoch for epoch, _ in maps["state"]] == [2, 4, 6]
    assert [round(v, 3) for _, v in maps["state"]] == [0.2, 0.4, 0.6]


def test_optimizer_state_round_trip_is_exact(tmp_path):
    from model.train.train_state import load_optimizer, save_optimizer

    torch.manual_seed(0)
    model = nn.Linear(3, 2)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    for _ in range(3):
        optimizer.zero_grad()
        model(torch.randn(4, 3)).sum().backward()
        optimizer.step()
    save_optimizer(optimizer, tmp_path / "last.optim", {"epoch": 7})
    fresh = torch.optim.AdamW(model.parameters(), lr=5.0)
    assert load_optimizer(fresh, tmp_path / "last.optim") == {"epoch": 7}
    assert fresh.param_groups[0]["lr"] == 1e-3
    for index, slots in optimizer.state_dict()["state"].items():
        for key, value in slots.items():
            assert torch.equal(torch.as_tensor(fresh.state_dict()["state"][index][key]),
                               torch.as_tensor(value))


def test_first_ctrl_c_waits_for_the_step_boundary_and_a_second_raises_at_once():
    import os
    import signal

    from model.train.interrupt import StepBoundaryInterrupt

    before = signal.getsignal(signal.SIGINT)
    stop = StepBoundaryInterrupt()
    with stop:
        os.kill(os.getpid(), signal.SIGINT)  # handled: no KeyboardInterrupt here
        assert stop.requested.is_set()
        with pytest.raises(KeyboardInterrupt):
            stop.check()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)  # the handler runs before kill returns
            time.sleep(1.0)
    assert signal.getsignal(signal.SIGINT) is before
