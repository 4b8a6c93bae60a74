"""ROS parameters of the PICO processes and their coercion, in one place.

`coerce` turns loosely typed parameter values (a params file may give 0 for 0.0) into a config
dataclass with one clear error line; the sim node (SimConfig) and the agent processes
(AgentConfig) both use it. An agent's parameters are AgentConfig's own fields, `preset` and one
per field of the decision settings (sim.settings.Settings, the same names as their YAML keys):
`preset` picks named settings, a single setting overrides its field (`-p goal_bias:=2.0`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from sim import settings as st
from sim.errors import InputError
from sim.settings import Settings


class ParamError(InputError):
    """A parameter value a node cannot run with."""


class AgentConfigError(ParamError):
    """A parameter value an agent cannot run with."""


def coerce(cls, values: dict, error: type[ParamError] = ParamError):
    """A `cls` dataclass from loosely typed values (YAML may give 0 for a float); keys that are not
    fields of `cls` are ignored; clear errors (raised as `error`)."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.name not in values or not isinstance(f.default, (bool, int, float, str)):
            continue
        v, t = values[f.name], type(f.default)
        if t is bool:
            if not isinstance(v, bool):
                raise error(f"parameter {f.name} must be true or false, got {v!r}")
        elif t is int:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v:
                raise error(f"parameter {f.name} must be an integer, got {v!r}")
            v = int(v)
        elif t is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise error(f"parameter {f.name} must be a number, got {v!r}")
            v = float(v)
        elif not isinstance(v, str):
            raise error(f"parameter {f.name} must be a string, got {v!r}")
        out[f.name] = v
    return cls(**out)


@dataclass(frozen=True)
class AgentConfig:
    """Per-agent settings (ROS parameters of the same names, see the module docstring).

    model: TorchScript file ("" = the shipped models/pico_default.pt).  n_agents: fleet size, for
    id checks and the start-up discovery wait (0 = unknown).  priority/fov/wait_steps/
    rounds_per_step/tie_break/rules: models.policy.PolicyConfig and models.cbrp.CBRPConfig.
    phase_deadline_s: how long a protocol phase waits for peers before its fallback.
    ready_timeout_s: how long to wait for the other agents' discovery before announcing readiness
    (creating the command publisher, which the sim waits for); settle_s: extra wait after that,
    so that the peers' side of the discovery has caught up too.
    diagnostics_every: publish /diagnostics every that many ticks (0: never).
    loss / loss_seed: each peer message the agent sends (state, beacon, cluster message,
    broadcast, claim, push) is lost with probability `loss`, drawn from
    default_rng([loss_seed, id]): a lossy network for robustness tests (0: none).
    draw_seed: the seed of the agent's random draws (a random-priority ablation, priority_noise):
    episode 0 draws from default_rng(draw_seed), episode e from default_rng([draw_seed, e]); -1:
    from default_rng(id) in every episode. `pico run --lifelong` gives each agent the seed `pico
    eval` gives it (models.policy.reset_draws), so that the two runs retrace each other.
    safe: enter a cell only when holding it (sim.safety.hold_one on the settled move: no
    following, not into a late neighbour's destination nor where a silent one could be); what
    `pico eval` does with delays; needs coordinate (the claims). `pico run` turns it on with delays
    or loss: without it a lost claim can let a follower into a cell whose occupant stays
    (docs/delays.md), so a real fleet runs with safe on. It needs n_agents: until every agent of
    the fleet has been heard once, none moves (one never heard could stand anywhere).
    preset / settings: the decision settings (sim.settings): with `shield` the agent sends the
    tick's Intent (logits, priority, stuck) instead of a Command, for a sim with `shield` on;
    `coordinate` and its rules exchange claims on /pico/claims (decentralised, any sim).
    """

    id: int = 0
    model: str = ""
    # lifelong runs (pico run --lifelong): an agent standing on its goal at tick t waits for the
    # goal stamped t that the sim's task assigner sends it (as it waits for an episode's first goal)
    lifelong: bool = False
    n_agents: int = 0
    priority: str = "learned"
    fov: int = 11
    wait_steps: int = 2
    rounds_per_step: int = 1
    tie_break: str = "lower_id"
    rules: str = "pico"  # the sim's step rules (sim/rules.py), which the claims settle moves for
    phase_deadline_s: float = 0.3
    ready_timeout_s: float = 30.0
    settle_s: float = 0.5
    diagnostics_every: int = 16
    loss: float = 0.0
    loss_seed: int = 0
    draw_seed: int = -1
    safe: bool = False
    preset: str = "paper"  # the name the settings started from (reported; `settings` is what runs)
    settings: Settings = field(default_factory=Settings)

    def __post_init__(self):
        if self.id < 0 or (self.n_agents and self.id >= self.n_agents):
            raise AgentConfigError(f"id {self.id} is not one of the {self.n_agents or '?'} agents")
        if self.draw_seed < -1:
            raise AgentConfigError(f"draw_seed must be -1 (seeded by the id) or a seed >= 0, got {self.draw_seed}")
        if self.n_agents < 0 or self.diagnostics_every < 0:
            raise AgentConfigError("n_agents and diagnostics_every must be >= 0")
        if not (np.isfinite(self.loss) and 0.0 <= self.loss <= 1.0):
            raise AgentConfigError(f"loss must be in [0, 1], got {self.loss}")
        for name in ("phase_deadline_s", "ready_timeout_s", "settle_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise AgentConfigError(f"{name} must be finite and >= 0, got {v}")
        if self.safe and not self.settings.coordinate:
            raise AgentConfigError("safe needs coordinate (it reads the claims)")
        if self.safe and not self.n_agents:
            raise AgentConfigError("safe needs n_agents (the fleet size): an agent never heard could stand anywhere")
        if self.preset not in st.PRESETS:
            raise AgentConfigError(f"unknown preset {self.preset!r}; choose from {', '.join(st.PRESETS)}")
        try:
            self.policy_config()
        except ValueError as e:
            raise AgentConfigError(str(e)) from None

    def policy_config(self):
        from models.cbrp import CBRPConfig
        from models.policy import PolicyConfig

        cb = CBRPConfig(fov=self.fov, wait_steps=self.wait_steps, rounds_per_step=self.rounds_per_step,
                        tie_break=self.tie_break)
        return PolicyConfig(cbrp=cb, priority=self.priority, settings=self.settings, rules=self.rules)


AGENT_FIELDS = tuple(f.name for f in dataclasses.fields(AgentConfig) if f.name != "settings")
AGENT_PARAMETERS = AGENT_FIELDS + st.NAMES  # every parameter an agent takes (`preset` among them)


def agent_config(values: dict) -> AgentConfig:
    """An AgentConfig from flat parameter values: its own fields, `preset` (default paper) and
    any single settings, which override the preset's."""
    try:
        s, name, _ = st.from_mapping(values)
        safe = values.get("safe", False)  # checked with the settings it goes with (it needs coordinate)
        if not isinstance(safe, bool):
            raise AgentConfigError(f"parameter safe must be true or false, got {safe!r}")
        cfg = coerce(AgentConfig, {k: v for k, v in values.items() if k != "safe"}, AgentConfigError)
        return dataclasses.replace(cfg, preset=name, settings=s, safe=safe)
    except AgentConfigError:
        raise
    except ValueError as e:
        raise AgentConfigError(str(e)) from None


def agent_parameters(cfg: AgentConfig) -> dict:
    """The flat parameter values of `cfg` (what each AGV node declares, what `pico run` passes)."""
    return {**{k: getattr(cfg, k) for k in AGENT_FIELDS}, **st.as_mapping(cfg.settings)}


def command_line_parameters(name: str) -> dict:
    """The parameters given on the command line (`--ros-args -p k:=v`), read by a throwaway node
    `name` that declares whatever it is given (the real node then checks them against its config)."""
    from rclpy.node import Node

    probe = Node(name, automatically_declare_parameters_from_overrides=True)
    values = {k: p.value for k, p in probe.get_parameters_by_prefix("").items()}
    probe.destroy_node()
    return values
