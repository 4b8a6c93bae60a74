# Parameters of a PICO agent process, for
#   pico-agent      --ros-args --params-file params/agent.yaml -p id:=3
#   pico-agent-host --ros-args --params-file params/agent.yaml -p ids:=[0,1,2,3]
# "/**" applies to every node of the process: the host node reads them, and each AGV node
# (/agv_<id>/pico_agent) declares the same values, read-only, for inspection.
# `-p name:=value` on the command line wins over this file.
# The decision settings: a preset (sim/settings.py: paper = the paper's harness, fleet = local
# coordination and its rules), and any single setting below it overrides the preset's value, with
# the field names of sim.settings.Settings (mask, unstick, shield, shield_beta, coordinate,
# yield_after, goal_bias, make_way, push, push_crowd, learn_distance, highways, lanes, priority_noise, ablation), e.g. `goal_bias: 2.0`;
# `ablation` (full | no_messages | random_priority | no_network | distance_moves, models/ablation.py)
# picks what decides, for `pico ablate`-style comparisons in ROS; `highways: 30` and `lanes: 3` the
# traffic guidance of warehouse maps (docs/lifelong.md).
/**:
  ros__parameters:
    n_agents: 16              # fleet size: id checks and the start-up discovery wait (0: unknown)
    model: ""                 # TorchScript model; "" = models/pico_default.pt
    priority: learned         # learned (the network's priority) | heuristic (-mh_t / mh_0)
    fov: 11                   # CBRP view = the observation window (odd)
    wait_steps: 2             # rounds an undefined agent waits for a head before it leads
    rounds_per_step: 1        # CBRP election rounds per tick
    tie_break: lower_id       # equal priorities: lower_id outranks | none
    phase_deadline_s: 0.3     # a protocol phase waits this long for peers, then falls back
    ready_timeout_s: 30.0     # wait this long for the other agents' discovery at start-up
    settle_s: 0.5             # then this much longer, before announcing readiness
    diagnostics_every: 16     # ticks between /diagnostics reports (0: never)
    loss: 0.0                 # each peer message this agent sends is lost with this probability (tests)
    safe: false               # enter a cell only when holding it (sim/safety.py; pico run: on with delays or loss; true on a real fleet)
    loss_seed: 0              # seeds the losses: default_rng([loss_seed, id])
    draw_seed: -1             # seeds a random mode's draws (episode 0: default_rng(draw_seed)); -1: by the id
    preset: fleet             # named decision settings: paper | fleet | warehouse
