"""Golden test of the shipped model: `pico eval` on the default model reproduces, episode by
episode, the records of the evaluation its card reports (first 10 episodes of two cells).

When models/pico_default.pt is replaced, regenerate tests/data/default_model_records.json from the
new card's evaluation JSON (the same `pico eval` command, --json)."""
import json
from pathlib import Path

import pytest

from models.export import load_model
from models.policy import DEFAULT_MODEL
from sim.paths import benchmarks_dir

ROOT = Path(__file__).resolve().parents[1]
SUITE = benchmarks_dir() / "20x20"  # (beside the checkout, else /work/shared: sim.paths)
GOLDEN = json.loads((ROOT / "tests" / "data" / "default_model_records.json").read_text())


@pytest.mark.skipif(not SUITE.is_dir(), reason="benchmark suite not present")
def test_default_model_reproduces_its_card_records(tmp_path):
    from pico_ros.cli import main

    cells = sorted(GOLDEN["cells"])
    out = tmp_path / "eval.json"
    assert main(["eval", "--planner", "pico", "--preset", "paper", "--suite", *[str(SUITE / c) for c in cells],
                 "--per-cell", "10", "--quiet", "--json", str(out)]) == 0
    got = {f"{c['agents']}agents_density{c['density']:g}": c["records"] for c in json.loads(out.read_text())["cells"]}
    for cell in cells:
        want = GOLDEN["cells"][cell]
        have = [{k: r[k] for k in want[0]} for r in got[cell]]
        for w, h in zip(want, have):
            assert Path(h["instance"]).name == Path(w["instance"]).name
            assert {k: h[k] for k in w if k != "instance"} == {k: w[k] for k in w if k != "instance"}, cell


def test_card_matches_the_golden_source():
    """The golden episodes and the card come from the same evaluation (regenerate both together)."""
    card = load_model(DEFAULT_MODEL).card
    assert card["eval"]["per_cell"] == 100 and card["eval"]["rules"] == "pico"
    cells = {f"{c['agents']}agents_density{c['density']:g}": c["SR"] for c in card["eval"]["cells"]}
    assert {k: cells[k] for k in GOLDEN["card_SR"]} == GOLDEN["card_SR"]


@pytest.mark.skipif(not SUITE.is_dir(), reason="benchmark suite not present")
def test_bench_model_eval_smoke():
    """`pico bench model --eval K`: skipping finished episodes leaves the results unchanged."""
    from models.benchmark import eval_skip

    rows = eval_skip(load_model(DEFAULT_MODEL), 3)
    assert [r["cell"] for r in rows] == ["8agents_density0", "16agents_density0"]
    assert all(r["same_results"] and r["stepped_s"] > 0 and r["skipped_s"] > 0 for r in rows)


@pytest.mark.skipif(not SUITE.is_dir(), reason="benchmark suite not present")
def test_learn_distance_unwinds_a_livelock_of_the_shipped_model():
    """32agents_density0/id31: with the coordinated setting but without learn_distance, two agents
    next to a goal loop every 9 ticks until the step limit (docs/training.md); with it, solved."""
    import numpy as np

    from models.policy import PicoPolicy, PolicyConfig
    from sim.env import BatchEnv
    from sim.settings import Settings
    from sim.movingai import load_instance

    inst = load_instance(SUITE / "32agents_density0" / "id31.map", SUITE / "32agents_density0" / "id31.scen")
    solved = {}
    for learn in (False, True):
        cfg = PolicyConfig(settings=Settings(coordinate=True, unstick=10, yield_after=5, goal_bias=2.0,
                                             make_way=True, learn_distance=learn))
        env, pol, rng = BatchEnv([inst], max_steps=256), PicoPolicy(None, cfg), np.random.default_rng(0)
        pol.reset(env, rng)
        while not env.done.all():
            env.step(pol.act(env, rng))
        solved[learn] = bool((env.pos == env.goals).all())
    assert solved == {False: False, True: True}


COORDINATED_GOLDEN = json.loads((ROOT / "tests" / "data" / "coordinated_records.json").read_text())


@pytest.mark.skipif(not SUITE.is_dir(), reason="benchmark suite not present")
def test_recommended_coordinated_setting_reproduces_its_card_records(tmp_path):
    """The default of `pico eval` (and `pico run`, `pico demo`), the fleet preset, gives episode by
    episode the records of the card's eval_coordinate, and the card's command (written when the
    default was the paper's harness) is that preset."""
    import argparse

    from pico_ros.cli import main
    from sim import settings

    card = load_model(DEFAULT_MODEL).card["eval_coordinate"]
    flags = card["command"].split("--per-cell 100 ")[1].split()
    p = argparse.ArgumentParser()
    settings.add_arguments(p, default_preset="paper")
    assert settings.from_args(p.parse_args(flags))[0] == settings.PRESETS["fleet"]
    cells = sorted(COORDINATED_GOLDEN["cells"])
    out = tmp_path / "eval.json"
    assert main(["eval", "--planner", "pico", "--suite", *[str(SUITE / c) for c in cells], "--per-cell", "10",
                 "--quiet", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert (res["preset"], res["overrides"]) == ("fleet", {})
    got = {f"{c['agents']}agents_density{c['density']:g}": c["records"] for c in res["cells"]}
    for cell in cells:
        want = COORDINATED_GOLDEN["cells"][cell]
        name = lambda r: {**r, "instance": Path(r["instance"]).name}  # noqa: E731  (paths differ by cwd)
        assert [name({k: r[k] for k in want[0]}) for r in got[cell]] == [name(w) for w in want], cell
