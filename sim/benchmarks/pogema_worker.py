"""Runs inside the separate pogema virtual environment (numpy <= 1.26.4): stdlib + pogema only.

Reads a JSON job {maps, starts, goals, actions, obs_radius} from stdin, steps every instance with
pogema's `priority` collision system (= the PICO harness), and writes {"seconds", "final"} to
stdout. Actions are in PICO-ROS ids and translated to pogema's move order here.
"""
import json
import sys
import time

# PICO-ROS (stay, east, south, west, north) -> pogema MOVES [[0,0],[-1,0],[1,0],[0,-1],[0,1]]
TO_POGEMA = [0, 4, 2, 3, 1]


def main():
    from pogema import GridConfig, pogema_v0

    job = json.load(sys.stdin)
    envs = []
    for m, s, g in zip(job["maps"], job["starts"], job["goals"]):
        cfg = GridConfig(map=m, agents_xy=[tuple(p) for p in s], targets_xy=[tuple(p) for p in g],
                         num_agents=len(s), on_target="nothing", collision_system="priority",
                         obs_radius=job["obs_radius"], max_episode_steps=10**6, seed=0)
        env = pogema_v0(grid_config=cfg)
        env.reset()
        envs.append(env)
    actions = job["actions"]  # [T][B][N]
    t0 = time.perf_counter()
    for step in actions:
        for env, a in zip(envs, step):
            env.step([TO_POGEMA[x] for x in a])
    seconds = time.perf_counter() - t0
    final = [[list(p) for p in env.grid.get_agents_xy(ignore_borders=True)] for env in envs]
    json.dump({"seconds": seconds, "final": final}, sys.stdout)


if __name__ == "__main__":
    main()
