# Parameters of a PICO agent process, for
#   pico-agent      --ros-args --params-file params/agent.yaml -p id:=3
#   pico-agent-host --ros-args --params-file params/agent.yaml -p ids:=[0,1,2,3]
# "/**" applies to every node of the process: the host node reads them, and each AGV node
# (/agv_<id>/pico_agent) declares the same values, read-only, for inspection.
# `-p name:=value` on the command line wins over this file.
/**:
  ros__parameters:
    n_agents: 16              # fleet size: id checks and the start-up discovery wait (0: unknown)
    model: ""                 # TorchScript model; "" = models/pico_default.pt
    priority: learned         # learned (the network's priority) | heuristic (-mh_t / mh_0)
    mask: false               # valid-action masking
    unstick: 0                # off the goal and not moved for K ticks: take the best valid move (0: off)
    fov: 11                   # CBRP view = the observation window (odd)
    wait_steps: 2             # rounds an undefined agent waits for a head before it leads
    rounds_per_step: 1        # CBRP election rounds per tick
    tie_break: lower_id       # equal priorities: lower_id outranks | none
    phase_deadline_s: 0.3     # a protocol phase waits this long for peers, then falls back
    ready_timeout_s: 30.0     # wait this long for the other agents' discovery at start-up
    settle_s: 0.5             # then this much longer, before announcing readiness
    diagnostics_every: 16     # ticks between /diagnostics reports (0: never)
    shield: false             # send intents (logits, priority) instead of commands, for a sim with shield: true
    coordinate: false         # settle moves from the claims of the agents in view (/pico/claims): no collisions
    yield_after: 0            # on the goal: step aside for a neighbour waiting K ticks off its goal (0: off)
    goal_bias: 0.0            # rank moves by logit - BETA * own distance to go on /map (0: off)
    make_way: false           # with coordinate: stayed while a higher priority claimed my cell -> step aside
    learn_distance: false     # with goal_bias: raise my cell's distance where I get stuck (LRTA*)
