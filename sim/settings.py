"""The agents' decision settings, written once: `Settings`, its named `PRESETS`, and everything
derived from its fields (the CLI flags of `pico eval` / `pico run` / `pico bench`, the agent nodes'
ROS parameters and the keys of params/agent.yaml, the options of the learned planners).

To add a setting: add a field to `Settings` with `setting(help=...)` metadata (and its check to
`__post_init__`); its flag, ROS parameter and YAML key follow from the field. Presets name whole
settings; a flag or parameter given alongside a preset overrides that one field.

It lives in `sim` (no torch, no rclpy) because `pico eval`'s command is in sim and sim imports
neither models nor pico_ros; models.policy.PolicyConfig and pico_ros.params.AgentConfig nest it.
"""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .pibt import ShieldConfig


class SettingsError(ValueError):
    """A settings value or preset name that cannot be used (one clear line)."""


def setting(default, help: str, flag: str | None = None, metavar: str | None = None):
    """A Settings field: its default, the help line of its flag (and ROS parameter), and the flag
    when it is not --<name with dashes>."""
    return field(default=default, metadata={"help": help, "flag": flag, "metavar": metavar})


_KIND_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a name"}
# What decides (models.ablation, `pico ablate`): the network, or stand-ins for its parts.
ABLATIONS = ("full", "no_messages", "random_priority", "no_network", "distance_moves")
DISTANCE_MOVES = ("no_network", "distance_moves")  # the ablations whose moves rank by the distance map
LEARNED_PRIORITY = ("full", "no_messages", "distance_moves")  # the ablations that keep the network's priority


def _is(v, kind) -> bool:
    if kind is bool:
        return isinstance(v, (bool, np.bool_))
    if kind is int:
        return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
    if kind is str:
        return isinstance(v, str)
    return isinstance(v, (float, np.floating))


@dataclass(frozen=True)
class Settings:
    """How each agent picks its move. The defaults are the paper's harness (greedy argmax, no
    coordination): PRESETS["paper"]."""

    mask: bool = setting(False, "valid-action masking (off in the paper's harness)")
    # The greedy policy's failures are agents that stop short of their goals for good
    # (docs/training.md); the rule uses only the agent's own position history and observation.
    unstick: int = setting(0, "an agent off its goal that has not moved for K ticks takes its best valid move "
                              "(0: off)", metavar="K")
    # PIBT over every agent's ranked moves (sim.pibt), so no move bumps; it needs the whole joint
    # action, so in ROS it runs where the commands meet (the sim node), not in the agents.
    shield: bool = setting(False, "choose the joint action with the PIBT collision shield (sim/pibt.py) from "
                                  "every agent's logits; in ROS the sim does, from the agents' intents")
    shield_beta: float = setting(ShieldConfig().beta, "the shield's distance weight: moves ranked by logit - BETA "
                                                      "* distance to go", metavar="BETA")
    # One round of move claims among the agents in view, ranked by the PICO priority; a move that
    # would not surely go becomes "stay". Decentralised: in ROS the agents exchange the claims.
    coordinate: bool = setting(False, "one more exchange among the agents in view: a move that would not surely "
                                      "go under the step rules becomes stay (sim/coordinate.py; no move collides; under "
                                      "--rules simultaneous an agent may follow any other)")
    # The neighbours' waiting ticks travel in the beacons.
    yield_after: int = setting(0, "an agent on its goal steps aside when a 4-neighbour has waited K ticks off "
                                  "its goal (0: off)", flag="--yield", metavar="K")
    # From the agent's own BFS distance map of the (known, static) map; 0 = the paper's observation.
    goal_bias: float = setting(0.0, "rank moves by logit - BETA * the distance to go from the agent's own distance "
                                    "map of the known map (0: off)", metavar="BETA")
    make_way: bool = setting(False, "with coordinate: an agent that stayed while a higher-priority agent claimed "
                                    "its cell takes its best other valid move at the next tick")
    # PIBT run by each agent over the agents it hears (sim.push): chains settle within the tick.
    push: bool = setting(False, "with coordinate: each agent claims its own move of PIBT over the agents in its "
                                "view, their ranked moves and priorities heard (sim/push.py; the claims stay the safety net)")
    # Where the aisles still flow, waiting a tick beats PIBT's second-best move (docs/lifelong.md).
    push_crowd: int = setting(0, "with push: an agent takes PIBT's move only when at least K other agents are in "
                                 "its view, else its own best move (0: always)", metavar="K")
    # LRTA*'s update (sim.distance.learn_distance).
    learn_distance: bool = setting(False, "with goal_bias: each agent raises the distance of its cell to 1 + the "
                                          "least among its free neighbours, so loops around blocked cells unwind")
    # Traffic guidance on the agents' own distance maps (sim.distance.corridor_directions): each
    # 1-wide corridor of the map gets a direction (parallel ones alternate), so opposite flows
    # take different aisles instead of meeting head-on where neither can pass.
    highways: int = setting(0, "with goal_bias (or a distance-ranked ablation): a move against a 1-wide "
                               "corridor's direction costs K steps in the agent's distance map (sim/distance.py; "
                               "0: off, plain BFS)", metavar="K")
    lanes: int = setting(0, "with highways: open cells get one-way lanes too (even rows east, odd west; even "
                            "columns south, odd north), a move against a lane costing L (0: off)", metavar="L")
    # A learned priority is a function of what the agent sees, so in a standing jam the same agents
    # rank last tick after tick; a fresh draw lets each go first sometimes (docs/lifelong.md).
    priority_noise: float = setting(0.0, "add SIGMA times a fresh uniform [0, 1) draw per agent and tick to the "
                                         "learned priority logit (it orders the claims, push and CBRP; 0: off)",
                                    metavar="SIGMA")
    # The judge of whether the network earns its place (models/ablation.py; `pico ablate` runs all).
    ablation: str = setting("full", "what decides (docs/ablation.md): full (the network), no_messages, "
                                    "random_priority, no_network, distance_moves", metavar="MODE")

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v, kind = getattr(self, f.name), type(f.default)
            if kind is float and isinstance(v, (int, np.integer)) and not isinstance(v, bool):
                object.__setattr__(self, f.name, float(v))
            elif not _is(v, kind):
                raise SettingsError(f"{f.name} must be {_KIND_NAMES[kind]}, got {v!r}")
        for name in ("unstick", "yield_after", "highways", "lanes", "push_crowd"):
            if getattr(self, name) < 0:
                raise SettingsError(f"{name} must be an int >= 0, got {getattr(self, name)!r}")
        if not (np.isfinite(self.goal_bias) and self.goal_bias >= 0):
            raise SettingsError(f"goal_bias must be a finite float >= 0, got {self.goal_bias!r}")
        if not (np.isfinite(self.priority_noise) and self.priority_noise >= 0):
            raise SettingsError(f"priority_noise must be a finite float >= 0, got {self.priority_noise!r}")
        try:
            ShieldConfig(beta=self.shield_beta)
        except ValueError as e:
            raise SettingsError(f"shield_beta: {e}") from None
        if self.make_way and not self.coordinate:
            raise SettingsError("make_way needs coordinate (it reads the claims)")
        if self.push and not self.coordinate:
            raise SettingsError("push needs coordinate (its moves are claimed)")
        if self.push_crowd and not self.push:
            raise SettingsError("push_crowd needs push (it says when PIBT's move is taken)")
        if self.learn_distance and not self.goal_bias:
            raise SettingsError("learn_distance needs goal_bias (it learns the distances the bias reads)")
        if self.ablation not in ABLATIONS:
            raise SettingsError(f"ablation must be one of {', '.join(ABLATIONS)}, got {self.ablation!r}")
        if self.highways and not self.goal_bias and self.ablation not in DISTANCE_MOVES:
            raise SettingsError("highways needs goal_bias or a distance-ranked ablation (it shapes the distances "
                                "the moves are ranked by)")
        if self.lanes and not self.highways:
            raise SettingsError("lanes needs highways (they are priced in the same guided distance)")
        if self.priority_noise and self.ablation not in LEARNED_PRIORITY:
            raise SettingsError(f"priority_noise is for the learned priority; ablation {self.ablation} draws it at random")
        if self.shield and self.ablation != "full":
            raise SettingsError("the ablations are for the decentralised policy, not the collision shield")
        if self.shield and (self.coordinate or self.goal_bias or self.yield_after):
            raise SettingsError("the shield chooses the joint action itself; coordinate, yield_after and "
                                "goal_bias are for the decentralised policy (use --preset paper --shield)")

    @property
    def tracks_still(self) -> bool:
        """Whether the ticks without moving are counted (unstick and yield_after use them)."""
        return bool(self.unstick or self.yield_after)

    def shield_config(self) -> ShieldConfig | None:
        """The collision shield's configuration, None when it is off."""
        return ShieldConfig(beta=self.shield_beta) if self.shield else None


PRESETS = {
    # The paper's test harness: greedy argmax of the logits, nothing else.
    "paper": Settings(),
    # The recommended decentralised setting, chosen on the validation suite (docs/training.md):
    # local coordination with its rules; collision-free without a central node.
    "fleet": Settings(coordinate=True, unstick=10, yield_after=5, goal_bias=3.0, make_way=True,
                      learn_distance=True),
    # Warehouse layouts (1-wide aisles, lifelong task streams, hundreds of robots): the fleet
    # setting with traffic guidance (one-way aisles and lanes), a quicker unstick, the network's
    # moves under a random priority, and PIBT's move where an agent sees 16 others; chosen on
    # generated warehouse floors (docs/lifelong.md). No yield: beside unstick 3 it never fired
    # (sim.settings.inert). Not for random maps: there the guidance costs SR (docs/lifelong.md).
    "warehouse": Settings(coordinate=True, unstick=3, yield_after=0, goal_bias=3.0, make_way=True,
                          learn_distance=True, highways=30, lanes=3, push=True, push_crowd=16,
                          ablation="random_priority"),
}
DEFAULT_PRESET = "fleet"  # of `pico eval` and `pico run` (`pico bench ros` keeps paper, its figures' baseline)
NAMES = tuple(f.name for f in dataclasses.fields(Settings))


def preset(name: str) -> Settings:
    if name not in PRESETS:
        raise SettingsError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    return PRESETS[name]


def resolve(preset_name: str, overrides: dict) -> Settings:
    """The preset with single fields replaced (loosely typed values: YAML may give 3 for 3.0)."""
    unknown = set(overrides) - set(NAMES)
    if unknown:
        raise SettingsError(f"unknown setting(s) {sorted(unknown)}; known: {', '.join(NAMES)}")
    return dataclasses.replace(preset(preset_name), **overrides)


def from_mapping(values: dict, default_preset: str = "paper") -> tuple[Settings, str, dict]:
    """From a flat mapping that may hold `preset` and any Settings field (ROS parameters, a params
    file, a planner's options; other keys are ignored) -> (settings, preset name, overrides)."""
    name = values.get("preset") or default_preset
    if not isinstance(name, str):
        raise SettingsError(f"preset must be a name, got {name!r}")
    overrides = {k: values[k] for k in NAMES if k in values and values[k] is not None}
    return resolve(name, overrides), name, overrides


def as_mapping(s: Settings) -> dict:
    """The settings as flat name -> value (ROS parameters, JSON)."""
    return {k: getattr(s, k) for k in NAMES}


def record(preset_name: str, overrides: dict) -> dict:
    """What a results JSON says of the settings: the preset's name, the overrides, and every field
    as it ran (a preset's fields may change between versions; the JSON keeps what was run)."""
    return {"preset": preset_name, "overrides": overrides, "settings": as_mapping(resolve(preset_name, overrides))}


# --- command-line flags ------------------------------------------------------------------------


def flag_of(name: str) -> str:
    f = {f.name: f for f in dataclasses.fields(Settings)}[name]
    return f.metadata.get("flag") or "--" + name.replace("_", "-")


def add_arguments(p: argparse.ArgumentParser, default_preset: str = DEFAULT_PRESET) -> None:
    """`--preset NAME` and one flag per Settings field (absent unless given: it then overrides
    the preset's value). Booleans get --x / --no-x."""
    g = p.add_argument_group("agent settings", "a preset, and single settings that override it")
    g.add_argument("--preset", default=default_preset, choices=list(PRESETS),
                   help=f"named settings (default {default_preset}; paper: the paper's harness; fleet: the "
                        "recommended decentralised setting, local coordination and its rules)")
    for f in dataclasses.fields(Settings):
        kind = type(f.default)
        values = ", ".join(f"{name} {getattr(s, f.name)}" for name, s in PRESETS.items())
        helptext = f"{f.metadata['help']} [{values}]"
        if kind is bool:
            g.add_argument(flag_of(f.name), dest=f.name, action=argparse.BooleanOptionalAction,
                           default=argparse.SUPPRESS, help=helptext)
        else:
            g.add_argument(flag_of(f.name), dest=f.name, type=kind, default=argparse.SUPPRESS,
                           metavar=f.metadata.get("metavar"), help=helptext)


def parse_assignment(text: str) -> tuple[str, object]:
    """`NAME=VALUE` -> (name, value typed as the Settings field: true/false for a boolean), for
    options that pass settings on to a policy they run (`pico datagen --fleet-set push=true`)."""
    name, sep, raw = text.partition("=")
    fields = {f.name: f for f in dataclasses.fields(Settings)}
    if not sep or name not in fields:
        raise SettingsError(f"expected NAME=VALUE with NAME one of {', '.join(NAMES)}, got {text!r}")
    kind = type(fields[name].default)
    if kind is bool:
        if raw.lower() not in ("true", "false", "1", "0"):
            raise SettingsError(f"{name} takes true or false, got {raw!r}")
        return name, raw.lower() in ("true", "1")
    try:
        return name, kind(raw)
    except ValueError:
        raise SettingsError(f"{name} takes a {kind.__name__}, got {raw!r}") from None


def to_flags(overrides: dict) -> list[str]:
    """The flags that give these overrides (what add_arguments parses back): --x / --no-x for a
    boolean, --x VALUE otherwise."""
    out = []
    for name, value in overrides.items():
        flag = flag_of(name)
        if isinstance(value, (bool, np.bool_)):
            out.append(flag if value else "--no-" + flag[2:])
        else:
            out += [flag, str(value)]
    return out


def from_args(args: argparse.Namespace) -> tuple[Settings, str, dict]:
    """(settings, preset name, overrides) from parsed add_arguments flags."""
    overrides = {k: getattr(args, k) for k in NAMES if hasattr(args, k)}
    return resolve(args.preset, overrides), args.preset, overrides


def inert(s: Settings) -> list[str]:
    """The fields that cannot act beside the others, one line each (describe adds them)."""
    out = []
    if s.unstick and s.yield_after > s.unstick:
        # the waiting count an agent announces restarts when it unsticks (models.policy.stuck_agents)
        out.append(f"yield_after {s.yield_after} never fires with unstick {s.unstick}: an agent's waiting count "
                   f"restarts when it unsticks (use yield_after <= unstick)")
    return out


def describe(preset_name: str, overrides: dict) -> str:
    """One line for a command's output: `settings: preset fleet, overrides goal_bias=2`, then a
    note per inert field (inert)."""
    more = ", ".join(f"{k}={v}" for k, v in overrides.items())
    line = f"settings: preset {preset_name}" + (f", overrides {more}" if more else ", no overrides")
    try:
        notes = inert(resolve(preset_name, overrides))
    except SettingsError:
        notes = []  # (the command reports the bad setting itself)
    return line + "".join(f"; note: {n}" for n in notes)


# --- asynchronous execution (`pico eval --async`, sim/async_exec.py) ------------------------------


@dataclass(frozen=True)
class AsyncSettings:
    """The world and protocol of execution without a global tick (sim.holding, sim.async_exec):
    each AGV moves on its own clock and its agent decides when it is idle at a cell."""

    move_s: float = setting(1.0, "nominal duration of one move in seconds", metavar="S")
    jitter: float = setting(0.2, "each move (and each stay) lasts move_s * (1 + U(-J, J))", metavar="J")
    stall_prob: float = setting(0.02, "a move stalls before it drives with probability P (League of Robot "
                                      "Runners 2026: 0.02)", metavar="P")
    stall_max: int = setting(5, "a stall lasts 1..K extra move durations (LoRR 2026: 5)", metavar="K")
    loss: float = setting(0.0, "each report is lost for each receiver with probability P", metavar="P")
    latency_s: float = setting(0.05, "a report arrives U(0, S] seconds after it is sent", metavar="S")
    beat_s: float = setting(0.25, "every agent sends its report at least this often (s)", metavar="S")
    patience_s: float = setting(1.0, "a claim not held within S seconds is withdrawn (the agent stayed) and "
                                     "it decides again", metavar="S")

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v, kind = getattr(self, f.name), type(f.default)
            if kind is float and _is(v, int):
                object.__setattr__(self, f.name, float(v))
            elif not _is(v, kind):
                raise SettingsError(f"{f.name} must be {_KIND_NAMES[kind]}, got {v!r}")
        for name in ("move_s", "beat_s", "patience_s", "latency_s"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise SettingsError(f"{name} must be a finite number > 0, got {getattr(self, name)!r}")
        if not 0 <= self.jitter < 1:
            raise SettingsError(f"jitter must be in [0, 1), got {self.jitter!r}")
        for name in ("stall_prob", "loss"):
            if not 0 <= getattr(self, name) <= 1:
                raise SettingsError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if self.stall_max < 1:
            raise SettingsError(f"stall_max must be an int >= 1, got {self.stall_max!r}")

    @property
    def min_move_s(self) -> float:
        """The shortest a move can take: what bounds how far a silent agent can have gone."""
        return self.move_s * (1 - self.jitter)


ASYNC_NAMES = tuple(f.name for f in dataclasses.fields(AsyncSettings))


def add_async_arguments(p: argparse.ArgumentParser, prefix: str = "--async-") -> None:
    """One flag per AsyncSettings field, `--async-<name with dashes>` (absent unless given)."""
    g = p.add_argument_group("asynchronous execution (with --async; sim/async_exec.py)")
    for f in dataclasses.fields(AsyncSettings):
        g.add_argument(prefix + f.name.replace("_", "-"), dest="async_" + f.name, type=type(f.default),
                       default=argparse.SUPPRESS, metavar=f.metadata.get("metavar"),
                       help=f"{f.metadata['help']} [{f.default}]")


def async_from_args(args: argparse.Namespace) -> AsyncSettings:
    return AsyncSettings(**{k: getattr(args, "async_" + k) for k in ASYNC_NAMES if hasattr(args, "async_" + k)})
