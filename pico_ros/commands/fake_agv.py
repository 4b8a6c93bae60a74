"""`pico fake-agv --id N --row R --col C ...`: one simulated AGV bridge (`pico-fake-agv`), its flags
the node's parameters (pico_ros.fake_agv.NodeConfig) spelled --move-s, --stall-prob, ..."""
from __future__ import annotations

import dataclasses

HELP = "run one simulated AGV as a bridge node (moves on its own clock, random stalls)"


def _fields():
    from pico_ros.fake_agv import NodeConfig

    return dataclasses.fields(NodeConfig)


def add_arguments(p):
    for f in _fields():
        flag = "--" + ("map" if f.name == "map_file" else f.name.replace("_", "-"))
        p.add_argument(flag, dest=f.name, type=type(f.default), default=f.default, help=f"default {f.default!r}")


def run(args) -> int:
    from pico_ros.fake_agv_node import main

    argv = ["pico-fake-agv", "--ros-args"]
    for f in _fields():
        v = getattr(args, f.name)
        if v != f.default:
            text = v if isinstance(v, str) else repr(v)
            argv += ["-p", f"{f.name}:={text}"]
    return main(argv)
