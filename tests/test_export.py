"""Export: the TorchScript module == the eager model; the card; the loader's errors."""
import json
import warnings

import pytest
import torch

from models.config import NetConfig
from models.export import card_path, export, load_model
from models.network import PicoNet

CFG = NetConfig(conv_channels=(8, 16), hidden=32, message=8, received_hidden=16)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(3)
    net = PicoNet(CFG).eval()
    path = tmp_path_factory.mktemp("m") / "tiny.pt"
    export(net, path, {"seed": 3, "data": "none (random init)"})
    return net, path


def test_exported_equals_eager(exported):
    net, path = exported
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the loader must not leak torch.jit deprecation warnings
        model = load_model(path)
    g = torch.Generator().manual_seed(4)
    obs = (torch.rand(7, 4, 11, 11, generator=g) < 0.3).float()
    goal = torch.randn(7, 3, generator=g)
    h, c = torch.randn(7, 32, generator=g), torch.randn(7, 32, generator=g)
    recv = torch.randn(7, 8, generator=g)
    with torch.no_grad():
        want = net.encode(obs, goal, h, c)
        got = model.module.encode(obs, goal, h, c)
        for w, x in zip(want, got):
            assert torch.allclose(w, x, atol=1e-6)
        assert torch.allclose(model.module.act(want[0], recv), net.act(want[0], recv), atol=1e-6)
        assert torch.allclose(model.module.aggregate(recv), recv.mean(0), atol=1e-6)
        one = model.module.encode(obs[:1], goal[:1], h[:1], c[:1])  # one agent, as a ROS node runs it
        assert torch.allclose(one[1], want[1][:1], atol=1e-5)


def test_card_beside_the_file(exported):
    _, path = exported
    cp = card_path(path)
    assert cp.name == "tiny.card.json"
    card = json.loads(cp.read_text())
    assert card["seed"] == 3 and card["data"] == "none (random init)"
    assert NetConfig.from_dict(card["config"]) == CFG
    assert set(card) >= {"git_commit", "train_wall_time_s", "eval", "format"}
    model = load_model(path)
    assert model.config == CFG and model.hidden_size == 32 and model.message_size == 8
    # Evaluators add their figures to the card beside the file; the loader sees them.
    card["eval"] = {"20x20": {"SR": 1.0}}
    cp.write_text(json.dumps(card))
    assert load_model(path).card["eval"] == {"20x20": {"SR": 1.0}}


def test_loader_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a PICO"):
        load_model(bad)
    other = tmp_path / "other.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(other))
    with pytest.raises(ValueError, match="not a PICO model file"):
        load_model(other)
