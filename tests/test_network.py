"""PicoNet: shapes of every step, the split steps == forward, sizes of the presets."""
import pytest
import torch

from models.config import NetConfig
from models.network import PicoNet

SMALL = NetConfig(conv_channels=(8, 8), hidden=32, message=8, received_hidden=8)


def rand_inputs(k, cfg, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = (torch.rand(k, 4, cfg.fov, cfg.fov, generator=g) < 0.3).float()
    goal = torch.rand(k, 3, generator=g) * torch.tensor([2.0, 2.0, 40.0]) - torch.tensor([1.0, 1.0, 0.0])
    return obs, goal


def test_step_shapes():
    torch.manual_seed(0)
    net = PicoNet(SMALL).eval()
    obs, goal = rand_inputs(5, SMALL)
    h = c = torch.zeros(5, 32)
    feats, prio, msg, h1, c1 = net.encode(obs, goal, h, c)
    assert feats.shape == (5, 32) and prio.shape == (5,) and msg.shape == (5, 8)
    assert h1.shape == c1.shape == (5, 32)
    assert torch.equal(feats, h1)
    assert net.aggregate(msg).shape == (8,)
    assert torch.allclose(net.aggregate(msg), msg.mean(0))
    assert net.aggregate(msg.reshape(1, 5, 8)).shape == (1, 8)
    assert net.act(feats, msg).shape == (5, 5)
    blocking, on_goal, value = net.heads(feats)
    assert blocking.shape == on_goal.shape == value.shape == (5,)


def test_message_from_cell():
    cfg = NetConfig(conv_channels=(8, 8), hidden=16, message=16, message_from_cell=True, received_hidden=8)
    net = PicoNet(cfg).eval()
    obs, goal = rand_inputs(3, cfg)
    _, _, msg, _, c1 = net.encode(obs, goal, torch.zeros(3, 16), torch.zeros(3, 16))
    assert torch.equal(msg, c1)
    with pytest.raises(ValueError, match="message == hidden"):
        NetConfig(hidden=64, message=32, message_from_cell=True)


@pytest.mark.parametrize("from_cell", [False, True])
def test_forward_equals_stepping(from_cell):
    cfg = NetConfig(conv_channels=(8, 8), hidden=16, message=16 if from_cell else 4,
                    message_from_cell=from_cell, received_hidden=8)
    torch.manual_seed(1)
    net = PicoNet(cfg).eval()
    t, g, n = 3, 2, 3
    obs, goal = rand_inputs(t * g * n, cfg, seed=2)
    obs = obs.reshape(t, g, n, 4, cfg.fov, cfg.fov)
    goal = goal.reshape(t, g, n, 3)
    routing = torch.softmax(torch.randn(t, g, n, n), -1)
    with torch.no_grad():
        out = net(obs, goal, routing)
        h = c = torch.zeros(g * n, 16)
        for i in range(t):
            feats, prio, msg, h, c = net.encode(obs[i].reshape(g * n, 4, cfg.fov, cfg.fov), goal[i].reshape(-1, 3), h, c)
            recv = torch.matmul(routing[i], msg.reshape(g, n, -1))
            logits = net.act(feats.reshape(g, n, -1), recv)
            assert torch.allclose(out["priority"][i], prio.reshape(g, n), atol=1e-5)
            assert torch.allclose(out["message"][i], msg.reshape(g, n, -1), atol=1e-5)
            assert torch.allclose(out["policy"][i], logits, atol=1e-5)
        assert torch.allclose(out["h"], h.reshape(g, n, -1), atol=1e-5)
        assert torch.allclose(out["c"], c.reshape(g, n, -1), atol=1e-5)
    assert out["value"].shape == out["blocking"].shape == out["on_goal"].shape == (t, g, n)


def test_paper_preset_sizes():
    net = PicoNet(NetConfig.paper())
    convs = [m for m in net.trunk if isinstance(m, torch.nn.Conv2d)]
    assert [m.out_channels for m in convs] == [128, 128, 128, 256, 256, 256, 500]
    assert net.lstm.hidden_size == 512 and net.received_fc.out_features == 512
    obs, goal = rand_inputs(2, NetConfig.paper())
    with torch.no_grad():
        feats, *_ = net.encode(obs, goal, torch.zeros(2, 512), torch.zeros(2, 512))
    assert feats.shape == (2, 512)


def test_config_roundtrip_and_errors():
    cfg = NetConfig.paper()
    assert NetConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown keys"):
        NetConfig.from_dict({"hiden": 3})
    with pytest.raises(ValueError):
        NetConfig(conv_channels=(8,))
