# Parameters of the sim node (pico_ros.sim_node.SimConfig), for
#   pico-sim --ros-args --params-file params/sim.yaml [-p name:=value ...]
# `-p name:=value` on the command line wins over this file.
/pico_sim:
  ros__parameters:
    map: ""                   # MovingAI .map; "" = generate instances from size/density/agents/seed
    scen: ""                  # MovingAI .scen for map
    agents: 16                # agents to use (0: all of the scen)
    episodes: 1
    seed: 0                   # seed of the instance generator
    size: 20                  # generated map side
    density: 0.1              # generated obstacle density
    rules: pico               # step rules: pico (one at a time, id order) | simultaneous
    max_steps: 256
    fov: 11
    resolution: 1.0           # metres per cell (map frame)
    cmd_deadline_s: 1.0       # per tick: wait this long for the agents' commands (missing = stay)
    first_deadline_s: 10.0    # an episode's first tick: the agents make their distance maps first
    start_timeout_s: 60.0     # wait this long for every agent before tick 0
    tick_period_s: 0.0        # minimum wall time per tick (0: as fast as the agents answer)
    results: ""               # results JSON path ("" = none)
    record_paths: true
    markers: true
    role_markers: false       # colour the markers by CBRP role (the sim then hears every agent's cluster message)
    executor: events          # events (EventsExecutor) | single
    shield: false             # choose the joint action from the agents' intents (sim/pibt.py); agents need shield: true
    shield_beta: 3.0          # the shield's weight of the distance to go against the policy's logits
    publish_obs: false        # also send each agent the sim's observation (/agv_<id>/obs, debug; the agents observe themselves)
    delay_prob: 0.0           # a move starts late with this probability per agent and tick (sim/delays.py; LoRR 2026: 0.02)
    delay_max: 5              # a late move waits 1..delay_max ticks
    recorders: 0              # bag recorders (pico run --bag): wait for their subscriptions before tick 0
