"""The loaded TorchScript model of an agent process: several agents' encode / act in one forward
pass (BatchingModule), and the warm-up before the first tick."""
from __future__ import annotations

import numpy as np


class BatchingModule:
    """The loaded TorchScript module, also able to run `encode` and `act` for several agents in
    one forward pass (64 agents: ~4 ms instead of ~40 ms on this CPU); the agents' policy code
    then takes its own row (AgentPolicy.encode(..., encoded=row), AgentPolicy.choose)."""

    def __init__(self, module):
        self.module = module
        self.batched = 0  # encodes computed in a batch

    def encode_many(self, items) -> list[tuple]:
        """items: (obs (4, F, F), goal_vec (3,), h (1, H), c (1, H)) per agent -> per agent the
        (features, priority, message, h, c) rows (each with a batch dimension of 1)."""
        import torch

        obs = torch.from_numpy(np.stack([o for o, _, _, _ in items]).astype(np.float32))
        gv = torch.from_numpy(np.stack([g for _, g, _, _ in items]).astype(np.float32))
        with torch.inference_mode():
            out = self.module.encode(obs, gv, torch.cat([h for _, _, h, _ in items]),
                                     torch.cat([c for _, _, _, c in items]))
        self.batched += len(items)
        return list(zip(*(t.split(1) for t in out)))  # (row k of each output: t[k:k + 1])

    def act_many(self, items) -> list:
        """act() of several agents in one forward pass: items (features (1, H), received (M,))
        -> each agent's logits (1, A)."""
        import torch

        with torch.inference_mode():
            out = self.module.act(torch.cat([f for f, _ in items]),
                                  torch.from_numpy(np.stack([r for _, r in items]).astype(np.float32)))
        return list(out.split(1))  # (out[k:k + 1] of each agent k)

    def encode(self, obs, goal_vec, h, c):
        return self.module.encode(obs, goal_vec, h, c)

    def act(self, features, received):
        return self.module.act(features, received)

    def aggregate(self, messages):
        return self.module.aggregate(messages)


def warm_up(model, fov: int, runs: int = 3) -> None:
    """Run the model a few times on zeros: TorchScript optimises a method on its first calls,
    which made an agent's first tick take ~0.4 s and miss its peers' deadlines."""
    import torch

    hs, ms = model.hidden_size, model.message_size
    with torch.inference_mode():
        for _ in range(runs):
            feats, *_ = model.module.encode(torch.zeros(1, 4, fov, fov), torch.zeros(1, 3),
                                            torch.zeros(1, hs), torch.zeros(1, hs))
            model.module.act(feats, torch.zeros(1, ms))
