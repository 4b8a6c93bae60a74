"""The key test: a full 8-agent episode through the real ROS nodes (`pico run`: the sim node and
two agent processes) follows the same trajectory, step for step, as the batched PicoPolicy that
`pico eval` runs, on the same pico-saved instance. Uses a randomly initialised exported model, so
it does not depend on training; masking makes the agents move (1500+ moves, several CBRP heads).
Deadlines are generous so that a busy CI machine cannot trigger a fallback (which the test would
report: it asserts that none happened)."""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch

from conftest_ros import ros_domain, ros_environ, ros_launch  # noqa: F401
from models.config import NetConfig
from models.export import export, load_model
from models.network import PicoNet
from models.policy import PicoPolicy, PolicyConfig, make_planner
from sim.env import BatchEnv
from sim.evaluate import EvalConfig, run_batch
from sim.movingai import load_instance
from sim.paths import benchmarks_dir
from sim.settings import Settings

CELL = "20x20/8agents_density0.2"


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    torch.manual_seed(7)
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    export(PicoNet(NetConfig(conv_channels=(8, 16), hidden=32, message=8, received_hidden=16)).eval(), path,
           {"seed": 7, "data": "none (random init)"})
    return path


# A small bias: the random model still wanders for the whole 256 steps; learn_distance changes the
# trajectory from step 12 on, so an agent that ignored it would show here.
COORDINATED = {"coordinate": True, "yield_after": 1, "goal_bias": 0.1, "make_way": True, "learn_distance": True}


def shield_settings(beta) -> dict:
    return {} if beta is None else {"shield": True, "shield_beta": beta}


def batched_paths(model_file, inst, mask=True, unstick=0, shield=None, local=None):
    env = BatchEnv([inst], max_steps=256)
    cfg = PolicyConfig(settings=Settings(mask=mask, unstick=unstick, **shield_settings(shield), **(local or {})))
    pol = PicoPolicy(load_model(model_file), cfg)
    rng = np.random.default_rng(0)
    pol.reset(env, rng)
    paths, heads, forced = [[p] for p in env.pos[0].tolist()], set(), 0
    while not env.done.all():
        env.step(pol.act(env, rng))
        heads |= set(np.flatnonzero(pol.state.role[0] == 1).tolist())
        forced += 0 if pol.last["stuck"] is None else int(pol.last["stuck"].sum())
        for p, q in zip(paths, env.pos[0].tolist()):
            p.append(q)
    return [[[c, r] for r, c in p] for p in paths], env.records()[0], heads, forced


@pytest.mark.parametrize("unstick,shield,local", [(0, None, None), (4, None, None), (4, 0.05, None), (2, None, COORDINATED)],
                         ids=["greedy", "unstick", "shield", "coordinate"])
def test_ros_run_equals_batched_policy(model_file, ros_launch, tmp_path, unstick, shield, local):
    m = benchmarks_dir() / CELL / "id00.map"
    if not m.exists():
        pytest.skip(f"benchmark instance {m} not available")
    inst = load_instance(m, m.with_suffix(".scen"))
    assert inst.n_agents == 8
    out, gif = tmp_path / "run.json", tmp_path / "run.gif"
    run = ros_launch([sys.executable, "-m", "pico_ros.cli", "run", "--preset", "paper", "--map", str(m),
                      "--model", str(model_file), "--procs", "2", "--mask", "--unstick", str(unstick), "--json", str(out), "--gif", str(gif), "--logs", str(tmp_path / "logs"),
                      "--timeout", "150", "--phase-deadline", "3", "--cmd-deadline", "10"]
                     + ([] if shield is None else ["--shield", "--shield-beta", str(shield)])
                     + ([] if local is None else ["--coordinate", "--yield", str(local["yield_after"]),
                                                  "--goal-bias", str(local["goal_bias"]), "--make-way",
                                                  "--learn-distance"]), "pico_run")
    assert run.wait(180) == 0, run.log()

    res = json.loads(out.read_text())
    assert res["planner"] == "pico-ros" and res["ros"]["agent_processes"] == 2
    cell = res["cells"][0]
    assert (cell["size"], cell["agents"], cell["density"], cell["episodes"]) == (20, 8, 0.2, 1)
    rec = cell["records"][0]
    want_paths, want_rec, heads, forced = batched_paths(model_file, inst, unstick=unstick, shield=shield, local=local)
    if shield is None and local is None:
        assert (forced > 0) == (unstick > 0)  # with --unstick the rule fired, on both sides alike
    steps = len(want_paths[0])  # 257 unless the episode was solved
    assert len(rec["paths"]) == 8 and len(rec["paths"][0]) == steps
    for t in range(steps):  # step for step, with the first differing step in the message
        got_t = [p[t] for p in rec["paths"]]
        want_t = [p[t] for p in want_paths]
        assert got_t == want_t, f"step {t}: ROS {got_t} != batched {want_t}"
    for k in ("CA", "CO", "OOB", "SR", "MS", "TM", "moves", "SOC"):
        assert rec[k] == want_rec[k], k
    assert rec["moves"] > (1000 if shield is None and local is None else 100) and len(heads) >= 2  # a real trajectory, with clusters
    if shield is not None or local is not None:
        assert rec["CA"] == 0 and want_rec["CA"] == 0  # the shield's joint actions / settled claims never bump
    if local is not None:
        assert res["ros"]["claims_dropped"] > 0  # the claims did turn moves into stays
    # The same records as `pico eval`'s own path (sim.evaluate.run_batch with the pico planner).
    opts = {"model": str(model_file), "mask": True, "unstick": unstick, **shield_settings(shield), **(local or {})}
    ev = run_batch(make_planner(opts), [inst], EvalConfig(),
                   np.random.default_rng(0))[0]
    assert {k: rec[k] for k in ("CA", "CO", "SR", "MS", "TM")} == {k: ev[k] for k in ("CA", "CO", "SR", "MS", "TM")}
    # Nothing was late, lost or dropped: the equality is not luck with fallbacks.
    assert rec["ros"]["missing_commands"] == 0 and not rec["ros"]["dropped_commands"]
    assert res["ros"]["agent_fallbacks"] == {} and res["ros"]["dropped_peer_messages"] == {}
    assert res["ros"]["unstick_moves"] == forced
    assert res["ros"]["shield_beta"] == shield
    assert sorted(res["ros"]["agents"]) == [str(i) for i in range(8)]
    assert all(a["ticks"] == steps - 1 for a in res["ros"]["agents"].values())

    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == steps and im.size == (320, 320)


def fleet_paths(inst, rules, push=False):
    """`pico eval`'s trajectory with the fleet preset (and push): env, paths [[col, row], ...] per agent."""
    env = BatchEnv([inst], max_steps=256, trace=True, rules=rules)
    pol = make_planner({"preset": "fleet", "rules": rules, **({"push": True} if push else {})})
    rng = np.random.default_rng(0)
    pol.reset(env, rng)
    while not env.done.all():
        env.step(pol.act(env, rng))
    return env, [[[c, r] for r, c in (p[0, i].tolist() for p in env.trace)] for i in range(inst.n_agents)]


@pytest.mark.parametrize("cell,rules,push", [("20x20/16agents_density0.1", "pico", False),
                                             ("20x20/64agents_density0.1", "pico", False),
                                             ("20x20/16agents_density0.1", "simultaneous", False),
                                             ("20x20/16agents_density0.1", "simultaneous", True)],
                         ids=["16", "64", "16-simultaneous", "16-simultaneous-push"])
def test_default_pico_run_equals_pico_eval_with_the_shipped_model(ros_launch, tmp_path, cell, rules, push):
    """Plain `pico run` (the default preset, fleet, and the shipped model; every agent builds its
    own observation from what it hears) follows `pico eval`'s trajectory step for step, and no
    observation travels; with `--rules simultaneous` too (the sim's rules and the agents' claims),
    and with `--push` (each agent's PIBT over the pushes in its view, sim/push.py)."""
    m = benchmarks_dir() / cell / "id00.map"
    if not m.exists():
        pytest.skip(f"benchmark instance {m} not available")
    inst = load_instance(m, m.with_suffix(".scen"))
    out = tmp_path / "run.json"
    run = ros_launch([sys.executable, "-m", "pico_ros.cli", "run", "--map", str(m), "--procs", "2", "--json", str(out),
                      "--gif", "", "--logs", str(tmp_path / "logs"), "--timeout", "400", "--phase-deadline", "5",
                      "--cmd-deadline", "20", "--rules", rules] + (["--push"] if push else []), "pico_run")
    assert run.wait(420) == 0, run.log()
    res = json.loads(out.read_text())
    assert res["preset"] == "fleet" and res["overrides"] == ({"push": True} if push else {})
    rec = res["cells"][0]["records"][0]
    assert rec["rules"] == rules
    env, want = fleet_paths(inst, rules, push)
    if push:  # PIBT changes this trajectory: an agent without push would show
        assert want != fleet_paths(inst, rules)[1]
    for t in range(len(want[0])):
        got_t, want_t = [p[t] for p in rec["paths"]], [p[t] for p in want]
        assert got_t == want_t, f"step {t}: ROS {got_t} != batched {want_t}"
    ev = env.records()[0]
    assert {k: rec[k] for k in ("CA", "CO", "SR", "MS", "TM", "VC", "SW")} == \
        {k: ev[k] for k in ("CA", "CO", "SR", "MS", "TM", "VC", "SW")}
    assert res["ros"]["agent_fallbacks"] == {} and rec["ros"]["missing_commands"] == 0
