"""PRIMAL's valid-action loss in imitation training: off by default, exact when on."""
import numpy as np
import torch
import torch.nn.functional as F

from models.train import Batch, chunk_losses
from sim.observe import observe


def _batch():
    grid = np.zeros((1, 3, 3), bool)
    grid[0, 0, 1] = True  # obstacle east of agent 0
    pos = np.array([[[0, 0], [1, 0]]])  # agent 1 south of agent 0
    goals = np.array([[[2, 2], [2, 0]]])
    obs, gv = observe(grid, pos, goals, fov=3)
    t = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a)[None], dtype=dt)  # add T
    ones = torch.ones(1, 1, 2)
    return Batch(t(obs), t(gv), pos[None], t([[2, 0]], torch.int64), ones, ones * 0, ones * 0, ones, ones * 0)


def test_valid_loss_off_by_default_and_exact_when_on():
    b = _batch()
    logits = torch.zeros(1, 1, 2, 5)
    out = {"policy": logits, "priority": torch.zeros(1, 1, 2), "blocking": torch.zeros(1, 1, 2),
           "on_goal": torch.zeros(1, 1, 2)}
    base, m0 = chunk_losses(out, b, slice(0, 1), 0.5)
    assert "valid_bce" not in m0
    loss, m1 = chunk_losses(out, b, slice(0, 1), 0.5, valid_coef=0.5)
    # agent 0 at (0, 0): stay ok, east obstacle, south agent, west and north off the map
    # agent 1 at (1, 0): stay, east, south ok; west off the map; north agent 0
    valid = torch.tensor([[1, 0, 0, 0, 0], [1, 1, 1, 0, 0]], dtype=torch.float32)
    want = F.binary_cross_entropy_with_logits(torch.zeros(2, 5), valid)
    assert torch.isclose(m1["valid_bce"], want)
    assert torch.isclose(loss, base + 0.5 * want)


def test_valid_loss_prefers_valid_moves():
    b = _batch()
    mk = lambda pol: {"policy": pol, "priority": torch.zeros(1, 1, 2), "blocking": torch.zeros(1, 1, 2),
                      "on_goal": torch.zeros(1, 1, 2)}
    good = torch.tensor([[[[5., -5, -5, -5, -5], [5, 5, 5, -5, -5]]]])
    bad = -good
    assert chunk_losses(mk(good), b, slice(0, 1), 0.5, 1.0)[1]["valid_bce"] < \
        chunk_losses(mk(bad), b, slice(0, 1), 0.5, 1.0)[1]["valid_bce"]
