"""`pico export`: a training checkpoint -> TorchScript model + card (models.export)."""
from __future__ import annotations

import argparse
import sys
import time

HELP = "export a training checkpoint to a TorchScript model file and its card"


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="training checkpoint: torch.save'd dict with 'config' "
                     "(NetConfig dict), 'model' (state_dict) and optionally 'card' (dict for the card)")
    src.add_argument("--random-init", action="store_true",
                     help="export a randomly initialised network (for tests and benchmarks)")
    p.add_argument("--out", default="models/pico_default.pt", help="output .pt (card written beside it)")
    p.add_argument("--seed", type=int, default=0, help="seed of --random-init")
    p.add_argument("--preset", choices=["default", "paper"], default="default",
                   help="network sizes of --random-init")


def load_checkpoint(path: str):
    """(PicoNet, card info) from a checkpoint dict {'config', 'model', 'card'?}."""
    import torch

    from models.config import NetConfig
    from models.network import PicoNet

    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ckpt, dict) or "config" not in ckpt or "model" not in ckpt:
        raise ValueError(f"{path}: a checkpoint must be a dict with 'config' and 'model' keys")
    net = PicoNet(NetConfig.from_dict(ckpt["config"]))
    net.load_state_dict(ckpt["model"])
    card = dict(ckpt.get("card") or {})
    card.setdefault("checkpoint", str(path))
    return net.eval(), card


def run(args) -> int:
    import torch

    from models.config import NetConfig
    from models.export import export
    from models.network import PicoNet

    t0 = time.time()
    try:
        if args.random_init:
            torch.manual_seed(args.seed)
            cfg = NetConfig.paper() if args.preset == "paper" else NetConfig()
            net, card = PicoNet(cfg).eval(), {"seed": args.seed, "data": "none (random init)"}
        else:
            net, card = load_checkpoint(args.checkpoint)
    except (OSError, ValueError, RuntimeError, KeyError) as e:
        print(f"pico export: {e}", file=sys.stderr)
        return 1
    cp = export(net, args.out, card)
    print(f"wrote {args.out} and {cp} ({time.time() - t0:.1f} s)")
    return 0
