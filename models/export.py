"""TorchScript export of the PICO network and the one loader used everywhere.

`export(model, path, card)` writes `<name>.pt`, a TorchScript module with the methods an agent
runs each tick (encode / aggregate / act, see models.network), and `<name>.card.json` beside it.
`load_model(path)` is the only function that reads a model file, so the format can change in one
place (torch 2.15 still loads TorchScript but warns that torch.jit is deprecated; silenced here).
"""
from __future__ import annotations

import json
import subprocess
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Tuple

import torch
from torch import Tensor, nn

from .config import NetConfig
from .cpu import keep_freed_memory
from .network import PicoNet

FORMAT = "pico-torchscript-1"


class _Exported(nn.Module):
    """What is scripted: the inference methods of PicoNet, nothing for training."""

    def __init__(self, net: PicoNet):
        super().__init__()
        self.net = net
        self.hidden_size: int = net.hidden_size
        self.message_size: int = net.message_size

    def forward(self, obs: Tensor, goal_vec: Tensor, h: Tensor, c: Tensor
                ) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        return self.net.encode(obs, goal_vec, h, c)

    @torch.jit.export
    def encode(self, obs: Tensor, goal_vec: Tensor, h: Tensor, c: Tensor
               ) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        return self.net.encode(obs, goal_vec, h, c)

    @torch.jit.export
    def aggregate(self, messages: Tensor) -> Tensor:
        return self.net.aggregate(messages)

    @torch.jit.export
    def act(self, features: Tensor, received: Tensor) -> Tensor:
        return self.net.act(features, received)


@contextmanager
def _quiet_jit():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=FutureWarning)
        warnings.filterwarnings("ignore", message=".*torch.jit.*")
        warnings.filterwarnings("ignore", message=".*TorchScript.*")
        yield


def script(net: PicoNet) -> torch.jit.ScriptModule:
    """The TorchScript module of `net` (eval mode, a copy: `net` itself is left as it was)."""
    import copy
    with _quiet_jit():
        return torch.jit.script(_Exported(copy.deepcopy(net).eval()))


def card_path(path) -> Path:
    p = Path(path)
    return p.with_name(p.stem + ".card.json")


def git_commit(cwd=None) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd or Path(__file__).parent,
                             capture_output=True, text=True, timeout=10)
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def make_card(cfg: NetConfig, **info) -> dict:
    """A model card: config, seed, data, commit, wall time, eval figures (filled in later)."""
    card = {"format": FORMAT, "config": cfg.to_dict(), "seed": None, "data": None,
            "git_commit": git_commit(), "train_wall_time_s": None, "eval": {}}
    card.update(info)
    return card


def export(model: PicoNet, path, card: dict | None = None) -> Path:
    """Write the TorchScript module to `path` and its card JSON beside it; returns the card path.

    The card always records the model's config and the format; other keys come from `card`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    full = make_card(model.cfg, **(card or {}))
    full["config"] = model.cfg.to_dict()
    full["format"] = FORMAT
    mod = script(model)
    with _quiet_jit():
        torch.jit.save(mod, str(path), _extra_files={"card.json": json.dumps(full)})
    cp = card_path(path)
    cp.write_text(json.dumps(full, indent=2) + "\n")
    return cp


@dataclass
class LoadedModel:
    """A loaded model: `module` has encode / aggregate / act (see models.network)."""

    module: torch.jit.ScriptModule
    config: NetConfig
    card: dict = field(default_factory=dict)
    path: str = ""

    @property
    def hidden_size(self) -> int:
        return self.config.hidden

    @property
    def message_size(self) -> int:
        return self.config.message


def load_model(path) -> LoadedModel:
    """Load a model file written by `export`. The card beside it, if present, wins over the copy
    embedded in the file (evaluators add their figures to it)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    extra = {"card.json": ""}
    try:
        with _quiet_jit():
            mod = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    except RuntimeError as e:
        raise ValueError(f"{path}: not a PICO TorchScript model ({e.__class__.__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from e
    embedded = json.loads(extra["card.json"] or "{}")
    if embedded.get("format") != FORMAT:
        raise ValueError(f"{path}: not a PICO model file (format {embedded.get('format')!r}, want {FORMAT!r})")
    card = embedded
    cp = card_path(path)
    if cp.is_file():
        try:
            card = {**embedded, **json.loads(cp.read_text())}
        except json.JSONDecodeError as e:
            raise ValueError(f"{cp}: malformed model card: {e}") from e
    mod.eval()
    keep_freed_memory()
    return LoadedModel(mod, NetConfig.from_dict(embedded["config"]), card, str(path))
