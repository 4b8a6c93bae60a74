"""The agents' decision settings are written once (sim/settings.py): flags, ROS parameters, YAML
keys and planner options all derive from the fields of Settings; presets; overrides."""
import argparse
import dataclasses
import json
import re
from pathlib import Path

import pytest
from hypothesis import given, settings as hsettings, strategies as st

from sim import settings
from sim.settings import PRESETS, Settings, SettingsError

ROOT = Path(__file__).resolve().parents[1]
FIELDS = dataclasses.fields(Settings)


def parser(default="fleet"):
    p = argparse.ArgumentParser()
    settings.add_arguments(p, default_preset=default)
    return p


def test_one_flag_per_field_and_the_presets():
    p = parser()
    flags = {a.dest: a.option_strings for a in p._actions if a.dest in settings.NAMES}
    assert set(flags) == set(settings.NAMES) == {f.name for f in FIELDS}
    assert flags["yield_after"] == ["--yield", "--no-yield"] or flags["yield_after"] == ["--yield"]
    assert flags["goal_bias"] == ["--goal-bias"] and flags["make_way"] == ["--make-way", "--no-make-way"]
    assert PRESETS["paper"] == Settings()  # the paper's harness: greedy, nothing else
    assert PRESETS["fleet"] == Settings(coordinate=True, unstick=10, yield_after=5, goal_bias=3.0, make_way=True,
                                        learn_distance=True)
    assert settings.DEFAULT_PRESET == "fleet"


def test_an_inert_yield_is_noted():
    """yield_after above unstick never fires (the announced waiting count restarts at unstick):
    the settings line says so; no preset has such a field."""
    assert settings.describe("fleet", {"unstick": 3}) == (
        "settings: preset fleet, overrides unstick=3; note: yield_after 5 never fires with unstick 3: an "
        "agent's waiting count restarts when it unsticks (use yield_after <= unstick)")
    assert settings.inert(dataclasses.replace(PRESETS["fleet"], unstick=5)) == []
    assert settings.inert(dataclasses.replace(PRESETS["fleet"], unstick=0)) == []  # no restart without unstick
    assert all(settings.inert(p) == [] for p in PRESETS.values())


def test_flags_override_the_preset_and_are_reported():
    s, name, over = settings.from_args(parser().parse_args(["--goal-bias", "2", "--no-learn-distance"]))
    assert name == "fleet" and over == {"goal_bias": 2.0, "learn_distance": False}
    assert s == dataclasses.replace(PRESETS["fleet"], goal_bias=2.0, learn_distance=False)
    assert settings.describe(name, over) == "settings: preset fleet, overrides goal_bias=2.0, learn_distance=False"
    s, name, over = settings.from_args(parser().parse_args(["--preset", "paper", "--shield", "--shield-beta", "1"]))
    assert (s.shield_config().beta, name, over) == (1.0, "paper", {"shield": True, "shield_beta": 1.0})
    assert settings.from_args(parser().parse_args([]))[1:] == ("fleet", {})
    with pytest.raises(SettingsError, match="make_way needs coordinate"):
        settings.from_args(parser().parse_args(["--no-coordinate"]))
    with pytest.raises(SystemExit):
        parser().parse_args(["--preset", "fast"])


@given(st.sampled_from(list(PRESETS)), st.integers(0, 20), st.booleans(), st.floats(0, 9, allow_nan=False))
@hsettings(max_examples=60, deadline=None)
def test_any_override_of_any_preset_comes_back_from_its_flags(name, unstick, mask, beta):
    over = {"unstick": unstick, "mask": mask, "shield_beta": round(beta, 3)}
    argv = ["--preset", name, "--unstick", str(unstick), "--mask" if mask else "--no-mask",
            settings.flag_of("shield_beta"), repr(over["shield_beta"])]
    got, got_name, got_over = settings.from_args(parser("paper").parse_args(argv))
    assert (got, got_name, got_over) == (settings.resolve(name, over), name, over)
    assert got == dataclasses.replace(PRESETS[name], **over)


def test_mapping_values_are_checked_with_one_clear_line():
    s, name, over = settings.from_mapping({"preset": "fleet", "goal_bias": 2, "model": "x.pt"})
    assert s.goal_bias == 2.0 and isinstance(s.goal_bias, float) and over == {"goal_bias": 2}
    assert settings.from_mapping({})[0] == PRESETS["paper"]  # library default: the paper's harness
    for bad, msg in [({"shield": 3.0}, "shield must be true or false"), ({"unstick": 1.5}, "unstick must be an integer"),
                     ({"unstick": -1}, "unstick must be an int >= 0"), ({"preset": "x"}, "unknown preset 'x'"),
                     ({"goal_bias": float("nan")}, "goal_bias must be a finite")]:
        with pytest.raises(SettingsError, match=msg):
            settings.from_mapping(bad)


def test_ros_parameters_and_the_params_file_derive_from_the_fields():
    from pico_ros.params import AGENT_PARAMETERS, agent_config, agent_parameters

    assert set(settings.NAMES) <= set(AGENT_PARAMETERS) and "preset" in AGENT_PARAMETERS
    cfg = agent_config({"preset": "fleet", "unstick": 4})
    params = agent_parameters(cfg)
    assert params["preset"] == "fleet" and params["unstick"] == 4 and params["coordinate"] is True
    assert agent_config(params) == cfg  # the parameters an AGV node declares give back its config
    yaml_keys = re.findall(r"^    (\w+):", (ROOT / "params" / "agent.yaml").read_text(), re.M)
    assert set(yaml_keys) <= set(AGENT_PARAMETERS) and "preset" in yaml_keys
    assert not set(yaml_keys) & set(settings.NAMES)  # the file names a preset, not a copy of its values


def _sources():
    for pkg in ("sim", "models", "pico_ros", "pico_msgs_py"):
        for p in sorted((ROOT / pkg).rglob("*.py")):
            if p != ROOT / "sim" / "settings.py":
                yield p


def _copy_patterns():
    """A hand-written add_argument of a setting's flag; a setting's name given a literal value
    (`goal_bias=3.0`, `"unstick": 10`, `mask: bool = False`; True alone is a legitimate choice)."""
    flags = [settings.flag_of(n) for n in settings.NAMES]
    flag_re = re.compile(r"""add_argument\(\s*["'](%s)["']""" % "|".join(map(re.escape, flags)))
    value_re = re.compile(r"""\b["']?(%s)["']?\s*(:\s*[\w|. ]+=|[:=])\s*(False|-?\d[\d.]*)\b"""
                          % "|".join(settings.NAMES))
    return flag_re, value_re


def test_no_stray_copy_of_the_settings():
    """A hand-written flag of a setting, or a literal value of one (a second default, a preset
    written out again), anywhere but sim/settings.py fails here."""
    flag_re, value_re = _copy_patterns()
    bad = []
    for p in _sources():
        for n, line in enumerate(p.read_text().splitlines(), 1):
            code = line.split("#")[0]
            if flag_re.search(code) or value_re.search(code):
                bad.append(f"{p.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not bad, "settings written again outside sim/settings.py:\n" + "\n".join(bad)


def test_the_stray_copy_check_can_fail():
    flag_re, value_re = _copy_patterns()
    assert flag_re.search('p.add_argument("--goal-bias", type=float, default=0.0)')
    assert value_re.search('COORDINATED = {"coordinate": True, "goal_bias": 3.0}') and not value_re.search("shield=True")
    assert value_re.search("    goal_bias: float = 0.0")
    assert not value_re.search("Settings(unstick=unstick)")


def test_eval_records_the_preset_overrides_and_settings(tmp_path, capsys):
    from pico_ros.cli import main
    from sim.generate import GenConfig, generate
    from sim.movingai import save_instance
    import numpy as np

    suite = tmp_path / "s" / "2agents_density0"
    save_instance(generate(GenConfig(6, 0.0, 2), np.random.default_rng(0)), suite, "i0")
    out = tmp_path / "r.json"
    assert main(["eval", "--planner", "greedy", "--suite", str(suite.parent), "--goal-bias", "2", "--quiet",
                 "--json", str(out)]) == 0
    assert "settings: preset fleet, overrides goal_bias=2.0" in capsys.readouterr().out
    res = json.loads(out.read_text())
    assert (res["preset"], res["overrides"]) == ("fleet", {"goal_bias": 2.0})
    assert res["settings"] == {**settings.as_mapping(PRESETS["fleet"]), "goal_bias": 2.0}  # every field as run
    assert main(["eval", "--planner", "greedy", "--suite", str(suite.parent), "--no-coordinate", "--quiet"]) == 1
    assert "pico eval: make_way needs coordinate" in capsys.readouterr().err


def test_to_flags_gives_back_the_overrides():
    import argparse

    from sim.settings import add_arguments, from_args, to_flags

    overrides = {"push": True, "make_way": False, "unstick": 7, "goal_bias": 0.5}
    assert to_flags(overrides) == ["--push", "--no-make-way", "--unstick", "7", "--goal-bias", "0.5"]
    p = argparse.ArgumentParser()
    add_arguments(p, default_preset="fleet")
    _, preset, back = from_args(p.parse_args(to_flags(overrides)))
    assert (preset, back) == ("fleet", overrides)


def test_parse_assignment_types_the_value_by_its_field():
    assert settings.parse_assignment("push=true") == ("push", True)
    assert settings.parse_assignment("push=0") == ("push", False)
    assert settings.parse_assignment("goal_bias=2") == ("goal_bias", 2.0)
    assert settings.parse_assignment("unstick=7") == ("unstick", 7)
    for bad, msg in (("push=maybe", "true or false"), ("unstick=x", "takes a int"), ("nope=1", "NAME=VALUE"),
                     ("push", "NAME=VALUE")):
        with pytest.raises(SettingsError, match=msg):
            settings.parse_assignment(bad)


def test_fleet_dagger_runs_the_policy_with_the_settings_given(tmp_path):
    from models.datagen import DataGenConfig, fleet_config, generate_dataset

    s = fleet_config(2.0, {"push": True}).settings
    assert s.push and s.coordinate and s.goal_bias == 2.0 and s.learn_distance
    assert not fleet_config(0.0, {"push": True}).settings.learn_distance
    assert fleet_config(None).rules == "pico" and fleet_config(None, None, "simultaneous").rules == "simultaneous"
    with pytest.raises(SettingsError, match="needs coordinate"):
        fleet_config(None, {"push": True, "coordinate": False})
    # the overrides are part of the data folder's config: another set cannot resume into it
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "datagen.json").write_text(json.dumps(
        {"seed": 0, "shard_size": 50, "sample": dataclasses.asdict(DataGenConfig().sample), "policy": "m.pt",
         "max_policy_steps": 128, "policy_fleet": True, "fleet_overrides": {"push": True}}))
    with pytest.raises(ValueError, match="another config"):
        generate_dataset(tmp_path / "d", DataGenConfig(episodes=1, policy="m.pt", policy_fleet=True), progress=False)


def test_the_waiting_count_restarts_at_unstick():
    """Why inert() notes a yield above unstick: an agent that never moves announces waiting
    counts that climb to unstick and restart (exact values over 9 ticks)."""
    import numpy as np

    from models.policy import stuck_agents

    still, prev = np.array([-1]), np.array([[0, 0]])
    pos, goal = np.array([[0, 0]]), np.array([[1, 1]])
    seen = []
    for _ in range(9):
        stuck, still, wait = stuck_agents(still, prev, pos, goal, 3)
        seen.append(int(wait[0]))
    assert seen == [0, 1, 2, 3, 1, 2, 3, 1, 2]
