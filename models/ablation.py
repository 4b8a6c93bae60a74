"""What decides in the policy pipeline: the network or a stand-in (`pico ablate`, issue 16).

Settings.ablation (sim.settings: --ablation MODE, the ROS parameter `ablation`) picks one; the five
run through the same code (models.policy: PicoPolicy and AgentPolicy), with every other setting
(coordination, unstick, yield, make-way, goal bias, learn_distance) as given:

  full             the network's priority, messages and moves;
  no_messages      as full, but every agent receives the zero vector instead of its cluster's
                   messages (the only way messages reach a decision);
  random_priority  the network's moves, but a fresh uniform random priority per agent and tick
                   (it ranks the claims, make-way, and the CBRP election);
  no_network       the network is never called: random priority, and moves ranked by the BFS
                   distance to go (the agent's own distance map, learn_distance included) with
                   random tie-breaks;
  distance_moves   the network's priority, moves ranked as in no_network.

Random draws come from one numpy Generator per agent (`agent_generators`), 6 numbers per agent and
tick whatever the setting (priority, then a tie-break key per action), so one agent alone
(AgentPolicy) given the same Generator draws what the batched policy draws for it (a ROS agent
seeds its own from AgentConfig.draw_seed, which `pico run --lifelong` sets as `pico eval` seeds
it, else from its id: docs/ablation.md). Settings.priority_noise draws them too, its noise
being the first.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.settings import ABLATIONS, LEARNED_PRIORITY  # (the names live with the settings; Settings.ablation picks one)

DRAWS = 6  # per agent and tick: the priority, then one tie-break key per action
TIE_SCALE = 0.5  # tie-break keys in [0, 0.5): distances to go differ by whole steps


@dataclass(frozen=True)
class Ablation:
    mode: str = "full"

    def __post_init__(self):
        if self.mode not in ABLATIONS:
            raise ValueError(f"ablation must be one of {', '.join(ABLATIONS)}, got {self.mode!r}")

    @property
    def learned_priority(self) -> bool:
        return self.mode in LEARNED_PRIORITY

    @property
    def network_moves(self) -> bool:
        return self.mode in ("full", "no_messages", "random_priority")

    @property
    def uses_network(self) -> bool:
        return self.learned_priority or self.network_moves

    @property
    def messages(self) -> bool:
        """Whether the received messages reach the decision (only through the network's moves)."""
        return self.network_moves and self.mode != "no_messages"

    @property
    def random(self) -> bool:
        """Whether the agents draw random numbers each tick."""
        return not (self.learned_priority and self.network_moves)


def agent_seeds(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Each agent's seed, int64 array of `shape`, drawn from `rng` (what agent_generators seeds with;
    `pico run` hands them to its ROS agents, AgentConfig.draw_seed)."""
    return rng.integers(0, 2 ** 63, size=shape, dtype=np.int64)


def generators_of(seeds: np.ndarray) -> np.ndarray:
    """One Generator per seed, an object array of the seeds' shape."""
    out = np.empty(seeds.shape, dtype=object)
    for idx, s in np.ndenumerate(seeds):
        out[idx] = np.random.default_rng(int(s))
    return out


def agent_generators(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """One Generator per agent, object array of `shape`, seeded from `rng` (shape's size draws)."""
    return generators_of(agent_seeds(rng, shape))


def draw(generators: np.ndarray) -> np.ndarray:
    """(...) Generators -> (..., DRAWS) uniform [0, 1) numbers, one row per agent."""
    flat = [g.random(DRAWS) for g in generators.ravel()]
    return np.asarray(flat, dtype=np.float64).reshape(generators.shape + (DRAWS,))


def distance_scores(next_dist: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """(..., 5) distances to go after each action, (..., 5) keys in [0, 1) -> scores: the
    shortest distance first, equal ones in random order (higher is better, as logits)."""
    return -np.asarray(next_dist, np.float64) + TIE_SCALE * keys
