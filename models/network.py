"""The PICO network (paper Fig. 4), split into the steps an agent runs each tick.

    encode(obs, goal_vec, h, c) -> (features, priority_logit, message, h, c)
        conv trunk on the 4 FOV channels + goal-vector FC -> FC -> FC (residual) -> LSTM;
        the priority head and the message head read the LSTM output (features).
    aggregate(messages (..., K, M)) -> broadcast (..., M): the mean, what a cluster head runs.
    act(features, received) -> action logits (..., 5): policy head on
        concat[features, FC(sigmoid(received))].
    heads(features) -> (blocking_logit, on_goal_logit, value): the training-only heads.
    forward(...): the whole thing over (T, G, N) sequences for training, with CBRP routing given
        as per-step weight matrices (see models.cbrp.routing_weights).

All methods are TorchScript-compatible; models.export scripts them.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch
from torch import Tensor, nn

from .config import NetConfig


class PicoNet(nn.Module):
    def __init__(self, cfg: NetConfig = NetConfig()):
        super().__init__()
        self.cfg = cfg
        c1, c2 = cfg.conv_channels
        layers: list[nn.Module] = []
        cin = cfg.in_channels
        for cout in (c1, c2):
            for _ in range(cfg.convs_per_block):
                layers += [nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU()]
                cin = cout
            layers.append(nn.MaxPool2d(2))
        side = (cfg.fov // 2) // 2  # 11 -> 5 -> 2
        layers += [nn.Conv2d(cin, cfg.hidden - cfg.goal_hidden, side), nn.ReLU(), nn.Flatten()]
        self.trunk = nn.Sequential(*layers)
        self.goal_fc = nn.Linear(3, cfg.goal_hidden)
        self.register_buffer("goal_scale", torch.tensor([1.0, 1.0, cfg.goal_dist_scale]), persistent=False)
        self.fc1 = nn.Linear(cfg.hidden, cfg.hidden)
        self.fc2 = nn.Linear(cfg.hidden, cfg.hidden)
        self.lstm = nn.LSTM(cfg.hidden, cfg.hidden)
        self.priority_head = nn.Linear(cfg.hidden, 1)
        self.message_head = nn.Linear(cfg.hidden, cfg.message)
        self.blocking_head = nn.Linear(cfg.hidden, 1)
        self.on_goal_head = nn.Linear(cfg.hidden, 1)
        self.value_head = nn.Linear(cfg.hidden, 1)
        self.received_fc = nn.Linear(cfg.message, cfg.received_hidden)
        self.policy_head = nn.Linear(cfg.hidden + cfg.received_hidden, cfg.n_actions)
        self.message_from_cell: bool = cfg.message_from_cell
        self.hidden_size: int = cfg.hidden
        self.message_size: int = cfg.message

    def _embed(self, obs: Tensor, goal_vec: Tensor) -> Tensor:
        """obs (K,4,f,f), goal_vec (K,3) -> (K, hidden), the LSTM input."""
        # channels_last: oneDNN's small convs and pools are several times faster in NHWC on CPU.
        x = self.trunk(obs.contiguous(memory_format=torch.channels_last))
        z = torch.cat([x, torch.relu(self.goal_fc(goal_vec * self.goal_scale))], -1)
        return torch.relu(self.fc2(torch.relu(self.fc1(z))) + z)

    def _outputs(self, out: Tensor, cell: Tensor) -> Tuple[Tensor, Tensor]:
        """(priority_logit, message) from the LSTM output and cell state."""
        msg = cell if self.message_from_cell else self.message_head(out)
        return self.priority_head(out).squeeze(-1), msg

    def encode(self, obs: Tensor, goal_vec: Tensor, h: Tensor, c: Tensor
               ) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """One tick for K agents: obs (K,4,f,f), goal_vec (K,3), h/c (K,hidden) ->
        features (K,hidden), priority_logit (K,), message (K,M), h, c."""
        h1, c1 = self._lstm_step(self._embed(obs, goal_vec), h, c)
        prio, msg = self._outputs(h1, c1)
        return h1, prio, msg, h1, c1

    def _lstm_step(self, z: Tensor, h: Tensor, c: Tensor) -> Tuple[Tensor, Tensor]:
        """One step of self.lstm as two matmuls (the same to float rounding; forward() runs the
        module over sequences). nn.LSTM on CPU goes through oneDNN's RNN primitive, whose set-up
        cost ~0.15 ms per call dominated one agent's tick (`pico bench model`)."""
        lstm = self.lstm
        g = (torch.nn.functional.linear(z, lstm.weight_ih_l0, lstm.bias_ih_l0)
             + torch.nn.functional.linear(h, lstm.weight_hh_l0, lstm.bias_hh_l0))
        i, f, u, o = g.chunk(4, -1)  # nn.LSTM's gate order: input, forget, cell, output
        c1 = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(u)
        return torch.sigmoid(o) * torch.tanh(c1), c1

    def aggregate(self, messages: Tensor) -> Tensor:
        """messages (..., K, M) -> (..., M): the mean a cluster head broadcasts."""
        return messages.mean(-2)

    def act(self, features: Tensor, received: Tensor) -> Tensor:
        """features (..., hidden), received (..., M) -> action logits (..., 5)."""
        r = torch.relu(self.received_fc(torch.sigmoid(received)))
        return self.policy_head(torch.cat([features, r], -1))

    def heads(self, features: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        """(blocking_logit, on_goal_logit, value), each features.shape[:-1]."""
        return (self.blocking_head(features).squeeze(-1), self.on_goal_head(features).squeeze(-1),
                self.value_head(features).squeeze(-1))

    def forward(self, obs: Tensor, goal_vec: Tensor, routing: Optional[Tensor] = None,
                h0: Optional[Tensor] = None, c0: Optional[Tensor] = None) -> Dict[str, Tensor]:
        """Training over sequences. obs (T,G,N,4,f,f), goal_vec (T,G,N,3) for G episodes of N
        agents; routing (T,G,N,N) with received = routing @ messages per step (None: every agent
        receives its own message); h0/c0 (G,N,hidden) or None (zeros).
        Returns policy (T,G,N,5) logits, priority/blocking/on_goal logits and value (T,G,N),
        message (T,G,N,M), received (T,G,N,M), features (T,G,N,hidden), h/c (G,N,hidden)."""
        t, g, n = obs.shape[0], obs.shape[1], obs.shape[2]
        k = g * n
        z = self._embed(obs.reshape((t * k,) + obs.shape[3:]), goal_vec.reshape(t * k, 3)).reshape(t, k, -1)
        if h0 is None or c0 is None:
            h0 = z.new_zeros(g, n, self.hidden_size)
            c0 = z.new_zeros(g, n, self.hidden_size)
        if self.message_from_cell:  # the cell state of every step is needed: step the LSTM
            outs, cells = [], []
            h, c = h0.reshape(1, k, -1), c0.reshape(1, k, -1)
            for i in range(t):
                o, (h, c) = self.lstm(z[i:i + 1], (h, c))
                outs.append(o[0])
                cells.append(c[0])
            out, cell = torch.stack(outs), torch.stack(cells)
        else:
            out, (h, c) = self.lstm(z, (h0.reshape(1, k, -1), c0.reshape(1, k, -1)))
            cell = out  # unused
        prio, msg = self._outputs(out, cell)
        feats = out.reshape(t, g, n, -1)
        msg = msg.reshape(t, g, n, -1)
        received = msg if routing is None else torch.matmul(routing.to(msg.dtype), msg)
        blocking, on_goal, value = self.heads(feats)
        return {
            "policy": self.act(feats, received), "priority": prio.reshape(t, g, n),
            "blocking": blocking, "on_goal": on_goal, "value": value, "message": msg,
            "received": received, "features": feats,
            "h": h.reshape(g, n, -1), "c": c.reshape(g, n, -1),
        }
