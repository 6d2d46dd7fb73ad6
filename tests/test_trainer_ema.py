"""The trainer's weight average (``TrainConfig.ema_power``): Diffusion Policy's warm-up, validation and the
stage's end on the average, and a resumed stage equal to an uninterrupted one."""

from __future__ import annotations

import pytest
import torch

from dpaftg_ctrl.policies.config import TrainConfig
from dpaftg_ctrl.policies.training.trainer import WeightAverage, train_loop

X = torch.randn(64, 3, generator=torch.Generator().manual_seed(1))
Y = X @ torch.tensor([[1.0], [-2.0], [0.5]]) + 0.3


class Killed(Exception):
    pass


def _fit(epochs: int, state_dir=None, resume: bool = False, ema: float | None = 0.75, kill_at: int = -1):
    torch.manual_seed(0)
    lin = torch.nn.Linear(3, 1)
    live: list[torch.Tensor] = []
    val_weights: list[torch.Tensor] = []

    calls = []

    def step(idx):
        calls.append(1)
        if len(calls) == kill_at:  # the process dies in the middle of an epoch
            raise Killed
        return {"loss": (lin(X[idx]) - Y[idx]).pow(2).mean()}

    def val_step(idx):
        val_weights.append(lin.weight.detach().clone())
        return {"loss": (lin(X[idx]) - Y[idx]).pow(2).mean()}

    def after(step_no, out):
        live.append(lin.weight.detach().clone())

    cfg = TrainConfig(epochs=epochs, batch_size=16, lr=0.05, ema_power=ema)
    res = train_loop("t", lin, lin.parameters(), step, 64, cfg=cfg, generator=torch.Generator().manual_seed(2),
                     val_step=val_step, n_val=16, state_dir=state_dir, resume=resume, progress=False,
                     after_step=after)
    return lin, res, live, val_weights


def test_the_decay_warms_up_and_is_capped():
    avg = WeightAverage([torch.nn.Parameter(torch.zeros(2))], power=0.75, max_decay=0.999)
    assert avg.decay(0) == 0.0  # the first step's weights are taken whole
    assert avg.decay(99) == pytest.approx(1 - 100 ** -0.75)
    assert avg.decay(10**9) == 0.999


def test_the_average_follows_the_recursion_and_swaps_back_and_forth():
    p = torch.nn.Parameter(torch.tensor([1.0, 2.0]))
    avg = WeightAverage([p], power=1.0)
    expected = p.detach().clone()
    for s, value in enumerate(([3.0, 2.0], [0.0, -1.0], [5.0, 5.0]), start=1):
        with torch.no_grad():
            p.copy_(torch.tensor(value))
        avg.update(s)
        d = avg.decay(s)
        expected = d * expected + (1 - d) * torch.tensor(value)
        torch.testing.assert_close(avg.shadow[0], expected)
    live = p.detach().clone()
    avg.swap()
    torch.testing.assert_close(p.detach(), expected)
    avg.swap()
    torch.testing.assert_close(p.detach(), live)


def test_a_stage_is_validated_and_ends_with_the_average():
    lin, res, live, val_weights = _fit(epochs=3)
    assert not torch.allclose(lin.weight, live[-1])  # not the last step's weights ...
    plain, _, plain_live, _ = _fit(epochs=3, ema=None)
    torch.testing.assert_close(plain.weight.detach(), plain_live[-1])  # ... which a stage without it ends with
    torch.testing.assert_close(lin.weight.detach(), val_weights[-1])  # the last validation saw the average
    assert not torch.allclose(val_weights[0], live[3])  # (the first epoch's 4 steps in: the average, not them)
    assert res.history["val_loss"][-1] < res.history["val_loss"][0]


def test_a_resumed_stage_ends_where_an_uninterrupted_one_does(tmp_path):
    whole, _, _, _ = _fit(epochs=4)
    with pytest.raises(Killed):
        _fit(epochs=4, state_dir=tmp_path / "state", kill_at=10)  # 4 steps an epoch: killed in the third
    resumed, res, _, _ = _fit(epochs=4, state_dir=tmp_path / "state", resume=True)
    assert res.epochs == 4
    torch.testing.assert_close(resumed.weight.detach(), whole.weight.detach())
    torch.testing.assert_close(resumed.bias.detach(), whole.bias.detach())


def test_resuming_a_state_saved_without_an_average_is_refused(tmp_path):
    _fit(epochs=1, state_dir=tmp_path / "state", ema=None)
    with pytest.raises(ValueError, match="no weight average"):
        _fit(epochs=2, state_dir=tmp_path / "state", resume=True)
