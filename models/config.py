"""Typed configuration of the PICO network (paper Fig. 4, FACTS section 3)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from sim.observe import CHANNEL_COUNTS


@dataclass(frozen=True)
class NetConfig:
    """Sizes of the network. The default is narrow enough to train on 2 CPU cores and to run
    64 agents in a few ms on one thread; `NetConfig.paper()` has the paper's / official code's sizes.

    conv_channels: channels of the two conv blocks (each `convs_per_block` 3x3 convs, then a 2x2
      max-pool); a final 2x2 conv maps the 2x2 map to `hidden - goal_hidden` features.
    goal_hidden: width of the goal-vector FC; hidden: FC and LSTM width.
    message: size of the message an agent sends; `message_from_cell` sends the LSTM cell state
      instead (then message == hidden), as the official code does.
    received_hidden: width of FC(sigmoid(received message)) feeding the policy head.
    goal_dist_scale: multiplies the goal distance |d| (<= 75) before the goal FC.
    in_channels: FOV channels (sim.observe): 4 the paper's, 8 with the per-move heuristic
      channels of the agent's BFS distance map, 9 with the normalised distance as well.
    """

    fov: int = 11
    in_channels: int = 4
    conv_channels: tuple[int, int] = (32, 64)
    convs_per_block: int = 1
    goal_hidden: int = 12
    hidden: int = 128
    message: int = 32
    message_from_cell: bool = False
    received_hidden: int = 64
    goal_dist_scale: float = 1.0 / 75.0
    n_actions: int = 5

    def __post_init__(self):
        object.__setattr__(self, "conv_channels", tuple(int(c) for c in self.conv_channels))
        if len(self.conv_channels) != 2 or min(self.conv_channels) < 1:
            raise ValueError(f"NetConfig.conv_channels must be two positive ints, got {self.conv_channels}")
        if self.fov < 4 or self.fov % 2 != 1:
            raise ValueError(f"NetConfig.fov must be odd and >= 5, got {self.fov}")
        if self.hidden <= self.goal_hidden or min(self.goal_hidden, self.convs_per_block, self.received_hidden) < 1:
            raise ValueError("NetConfig: need hidden > goal_hidden >= 1, convs_per_block >= 1, received_hidden >= 1")
        if self.message_from_cell and self.message != self.hidden:
            raise ValueError(f"NetConfig: message_from_cell needs message == hidden ({self.hidden}), got {self.message}")
        if self.in_channels not in CHANNEL_COUNTS:
            raise ValueError(f"NetConfig.in_channels must be one of {CHANNEL_COUNTS}, got {self.in_channels}")
        if self.message < 1:
            raise ValueError(f"NetConfig.message must be >= 1, got {self.message}")

    @classmethod
    def paper(cls) -> "NetConfig":
        """3x conv128, pool, 3x conv256, pool, conv2x2 -> 500; goal FC 12; FC512, FC512 residual,
        LSTM 512; the message is the LSTM cell state; FC512 on the received message."""
        return cls(conv_channels=(128, 256), convs_per_block=3, goal_hidden=12, hidden=512,
                   message=512, message_from_cell=True, received_hidden=512, goal_dist_scale=1.0)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["conv_channels"] = list(self.conv_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "NetConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"NetConfig: unknown keys {sorted(unknown)}")
        return cls(**d)
