"""`pico run` tells the truth (issue 14): input checked before anything starts, one line and exit
2 for bad input in every subcommand, incomplete episodes out of the averages, and a non-zero exit
when a child crashed or an episode did not complete. No ROS processes start here."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pico_ros.cli import main
from pico_ros.commands.run import JobResult, results_json
from sim.instance import Instance
from sim.movingai import save_instance

MAP_OK = "type octile\nheight 3\nwidth 3\nmap\n...\n...\n...\n"


@pytest.fixture
def files(tmp_path):
    inst = Instance(np.zeros((5, 5), bool), np.array([[0, 0], [4, 4]]), np.array([[4, 0], [0, 4]]), name="two")
    m, scen = save_instance(inst, tmp_path, "two")
    (tmp_path / "short.map").write_text("type octile\nheight 3\nwidth 3\nmap\n...\n..\n")
    (tmp_path / "short.scen").write_text("version 1\n")
    (tmp_path / "trunc.pt").write_bytes((Path(__file__).parents[1] / "models" / "pico_default.pt").read_bytes()[:4000])
    return tmp_path, m, scen


@pytest.mark.parametrize("argv,line", [
    (["run", "--map", "{d}/short.map", "--scen", "{d}/short.scen"], "pico run: {d}/short.map:7: header says height 3, found 2 map rows"),
    (["run", "--map", "{d}/missing.map"], "pico run: {d}/missing.map not found"),
    (["run", "--map", "{m}", "--agents", "3"], "pico run: {s}: asked for 3 agents, the scen has 2"),
    (["run", "--map", "{m}", "--episodes", "0"], "pico run: --episodes must be >= 1"),
    (["run", "--map", "{m}", "--max-steps", "0"], "pico run: max_steps must be >= 1, got 0"),
    (["run", "--map", "{m}", "--cmd-deadline", "nan"], "pico run: cmd_deadline_s must be finite and >= 0, got nan"),
    (["run", "--map", "{m}", "--tick-period", "-0.5"], "pico run: tick_period_s must be finite and >= 0, got -0.5"),
    (["run", "--map", "{m}", "--procs", "-1"], "pico run: --procs and --agents-per-proc must be >= 0"),
    (["run", "--map", "{m}", "--model", "{d}/nope.pt"], "pico run: model {d}/nope.pt not found (train one, or `pico export --random-init`)"),
    (["run", "--map", "{m}", "--preset", "paper", "--make-way"], "pico run: make_way needs coordinate (it reads the claims)"),
    (["run", "--map", "{m}", "--goal-bias", "nan"], "pico run: goal_bias must be a finite float >= 0, got nan"),
    (["run", "--map", "{m}", "--model", "{d}/trunc.pt"], None),
    (["run", "--async", "--map", "{m}", "--delay-prob", "0.1", "--episodes", "2"],
     "pico run: pico run --async runs one episode with the holding rule; leave out --delay-prob, --episodes"),
    (["run", "--async", "--map", "{m}", "--async-latency-s", "0.1"],
     "pico run: pico run --async runs one episode with the holding rule; leave out --async-latency-s (the transport's own)"),
    (["run", "--async", "--map", "{m}", "--async-jitter", "1.5"], "pico run: jitter must be in [0, 1), got 1.5"),
    (["run", "--async", "--map", "{m}", "--loss", "2"], "pico run: --loss must be in [0, 1], got 2.0"),
    (["run", "--async", "--map", "{m}", "--push"],
     "pico run: push (PIBT over one tick's moves) needs a global tick, and asynchronous execution has none; on "
     "warehouse floors use the warehouse preset's guidance without it: --preset fleet --highways 30 --lanes 3 "
     "--unstick 3"),
    (["run", "--async", "--map", "{d}/missing.map"], "pico run: {d}/missing.map not found"),
    (["run", "--async", "--map", "{m}", "--agvs-per-proc", "0"],
     "pico run: --agvs-per-proc must be >= 1 and goes with --bridges fake, got 0"),
    (["run", "--map", "{m}", "--bridges", "fake", "--async-stall-prob", "0.1"],
     "pico run: --async-stall-prob, --bridges: only with --async"),
    (["plan", "--map", "{d}/missing.map", "--scen", "{s}"], "pico plan: {d}/missing.map:0: cannot read: No such file or directory"),
    (["replay", "--map", "{d}/short.map", "--scen", "{s}", "--paths", "{d}/x.json"], "pico replay: {d}/short.map:7: header says height 3, found 2 map rows"),
])
def test_bad_input_is_one_line_and_exit_2(files, capsys, argv, line):
    d, m, s = files
    fill = lambda a: a.format(d=d, m=m, s=s)
    rc = main([fill(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    if line is not None:
        assert err == fill(line)
    else:
        assert err.startswith("pico run: ")


def _record(ep, sr, complete=True):
    return {"episode": ep, "SR": sr, "CR": 0.0, "CA": 0, "CO": 0, "MS": 10 * (ep + 1), "SOC": 1, "TM": 0,
            "complete": complete, "ros": {"missing_commands": 0}}


def test_incomplete_episodes_are_kept_but_not_averaged(files):
    from sim.metrics import FIELDS

    d, m, scen = files
    inst = Instance(np.zeros((5, 5), bool), np.array([[0, 0], [4, 4]]), np.array([[4, 0], [0, 4]]), name=str(scen))
    recs = [_record(0, 100.0), _record(1, 50.0), _record(2, 0.0, complete=False)]
    recs = [{**r, **{f: r.get(f, 0) for f in FIELDS}} for r in recs]
    sim_out = {"config": {"rules": "pico", "max_steps": 64, "seed": 0}, "episodes": recs,
               "topics": {"received": {}, "sent": {"/agv_0/obs": 3}}}
    cell = results_json(sim_out, inst, m, [], 1.0)["cells"][0]
    assert (cell["episodes"], cell["incomplete"], cell["SR"], cell["MS"]) == (2, 1, 75.0, 15.0)
    assert [r["episode"] for r in cell["records"]] == [0, 1, 2]
    res = results_json(sim_out, inst, m, [], 1.0)
    assert res["ros"]["topics"]["sim"]["sent"] == {"/agv_0/obs": 3}


def test_job_result_failure_line():
    ok = JobResult({"episodes": [_record(0, 100.0)]}, [], 1.0, None, 0)
    assert ok.failure(1) == ""
    cut = JobResult({"episodes": [_record(0, 100.0), _record(1, 0.0, False)]}, [], 1.0, 2, 130)
    assert cut.failure(2) == "1 of 2 episode(s) completed"
    crash = JobResult(None, [], 1.0, None, -11, ["the sim (exit -11)"], timed_out=True)
    assert crash.failure(1) == "the sim (exit -11) crashed; the --timeout stopped it; 0 of 1 episode(s) completed"


def test_the_fleet_processes_argv(tmp_path):
    from pico_ros.fleet_run import FleetJob, agents_argv, fake_agv_argv, monitor_argv
    from sim.settings import AsyncSettings

    job = FleetJob(tmp_path / "m.map", tmp_path / "m.scen", 5, [[0, 1, 2], [3, 4]], "", tmp_path, overrides={"unstick": 3},
                   world=AsyncSettings(move_s=2.0, jitter=0.25, stall_prob=0.1, stall_max=3), loss=0.05, seed=7)
    one, three = fake_agv_argv(job, 4), fake_agv_argv(job, range(0, 3))
    assert one[one.index("--ros-args") + 1:][:2] == ["-p", "id:=4"] and "ids:=[0,1,2]" in three
    for want in ("move_s:=2.0", "jitter_s:=0.5", "stall_prob:=0.1", "stall_max_s:=6.0", "seed:=7"):
        assert want in one
    agents = agents_argv(job, 1, [3, 4])
    for want in ("ids:=[3,4]", "n_agents:=5", "model:=''", "settings:='{\"unstick\":3}'", "min_move_s:=1.5",
                 "loss:=0.05", f"ready_file:={tmp_path}/agents1.ready"):
        assert want in agents, (want, agents)
    assert f"results:={tmp_path}/monitor.json" in monitor_argv(job)


def test_the_step_rules_reach_the_sim_and_every_agent(tmp_path):
    """`pico run --rules simultaneous`: the sim steps by them and the agents' claims settle for
    them (AgentConfig.rules -> PolicyConfig.rules), one value for both."""
    from pico_ros.commands.run import Job, agent_argv, agent_config, sim_argv

    job = Job(tmp_path / "m.map", tmp_path / "m.scen", 2, [[0, 1]], "", tmp_path, rules="simultaneous")
    assert "rules:=simultaneous" in sim_argv(job) and "rules:=simultaneous" in agent_argv(job, 0, [0, 1])
    assert agent_config(job).policy_config().rules == "simultaneous"
    assert "rules:=pico" in sim_argv(Job(tmp_path / "m.map", tmp_path / "m.scen", 2, [[0, 1]], "", tmp_path))


def test_the_task_rules_reach_the_sim_as_its_parameters(tmp_path):
    """`pico run --lifelong --max-working 0.3 --swap-tasks --redispatch`: each task rule is one
    sim parameter of the same name; rules left at their defaults are not passed."""
    from pico_ros.commands.run import Job, sim_argv
    from sim.lifelong import TaskRules

    def params(tasks):
        job = Job(tmp_path / "m.map", tmp_path / "m.scen", 2, [[0, 1]], "", tmp_path, lifelong=True, tasks=tasks)
        argv = sim_argv(job)
        return [a for a in argv if a.split(":=")[0] in ("max_working", "swap_tasks", "redispatch")]

    assert params(TaskRules(0.3, swap_tasks=True, redispatch=True)) == [
        "max_working:=0.3", "swap_tasks:=true", "redispatch:=true"]
    assert params(TaskRules(redispatch=True)) == ["redispatch:=true"]
    assert params(TaskRules()) == []


def test_the_tick_period_reaches_the_sim(files):
    """`pico run --tick-period S` becomes the sim's tick_period_s (0, as fast as the agents answer, by default)."""
    import argparse

    from pico_ros.commands.run import add_arguments, prepare, sim_argv

    d, m, _ = files
    p = argparse.ArgumentParser()
    add_arguments(p)
    job = prepare(p.parse_args(["--map", str(m), "--logs", str(d / "a"), "--tick-period", "0.25"]))[1]
    assert "tick_period_s:=0.25" in sim_argv(job)
    assert "tick_period_s:=0.0" in sim_argv(prepare(p.parse_args(["--map", str(m), "--logs", str(d / "b")]))[1])


def test_the_agents_hold_their_cells_whenever_messages_may_be_late_or_lost(files, capsys):
    """`pico run`'s --safe is on by default with --delay-prob or --loss: with a lost claim two
    agents may settle a file of moves differently, so a follower drives into a cell whose occupant
    stays (tests/test_loss.py); --no-safe turns it off."""
    import argparse

    from pico_ros.commands.run import add_arguments, prepare

    d, m, _ = files
    p = argparse.ArgumentParser()
    add_arguments(p)
    runs = iter(range(10))

    def safe(*extra):
        return prepare(p.parse_args(["--map", str(m), "--logs", str(d / f"logs{next(runs)}"), *extra]))[1].safe

    assert not safe() and "--safe" not in capsys.readouterr().err
    assert safe("--loss", "0.05") and "note: --loss turns --safe on" in capsys.readouterr().err
    assert safe("--delay-prob", "0.02") and "--safe" not in capsys.readouterr().err
    assert not safe("--loss", "0.05", "--no-safe") and "--safe" not in capsys.readouterr().err


def test_push_reaches_every_agents_policy(files, tmp_path):
    """`pico run --push` (over the default preset, fleet): the setting goes to every agent process
    as a ROS parameter, which gives their PolicyConfig push; and a bag records /pico/pushes."""
    import argparse

    from pico_ros.commands.run import add_arguments, agent_argv, prepare, recorder_argv
    from pico_ros.params import agent_config

    d, m, _ = files
    p = argparse.ArgumentParser()
    add_arguments(p)
    _, job, preset, overrides = prepare(p.parse_args(["--map", str(m), "--push", "--logs", str(tmp_path / "logs"),
                                                      "--bag", str(tmp_path / "bag")]))
    assert (preset, overrides, job.settings.push) == ("fleet", {"push": True}, True)
    argv = agent_argv(job, 0, [0, 1])
    params = dict(a.split(":=", 1) for a in argv[argv.index("--ros-args") + 1:] if a != "-p")
    assert params["push"] == "true" and params["coordinate"] == "true"
    typed = {k: {"true": True, "false": False}.get(v, v) for k, v in params.items() if k in ("push", "coordinate", "preset")}
    assert agent_config(typed).policy_config().settings.push is True
    assert "/pico/pushes" in next(a for a in recorder_argv(job) if a.startswith("topics:="))
    plain = prepare(p.parse_args(["--map", str(m), "--logs", str(tmp_path / "logs2")]))[1]
    assert "push:=false" in agent_argv(plain, 0, [0, 1]) and "/pico/pushes" not in " ".join(recorder_argv(plain))


def test_a_fleet_beyond_the_shared_queues_is_told_so():
    """pico run warns when its processes may lose peer messages: 400 agents in 4 processes with
    queues of 128 timed out in every phase (pico_msgs_py/topics.py SHARED_DEPTH)."""
    from pico_msgs_py.topics import SHARED_DEPTH, SHARED_QOS
    from pico_ros.commands.run import depth_note

    assert SHARED_QOS.depth == SHARED_DEPTH == 1024
    assert depth_note(512, 4) is None and depth_note(5000, 1) is None  # one process: delivered in-process
    assert depth_note(513, 2) == ("513 agents in 2 processes: the shared topics hold 1024 messages, so a process "
                                  "that falls behind loses peer messages and waits out its phase deadlines; run "
                                  "them in one process (--agents-per-proc 513) or at most 512 agents")


def test_a_run_whose_agents_could_not_keep_up_says_so():
    """pico run's hint when over 5 % of the commands came too late (the run then measures the host)."""
    from pico_ros.commands.run import missed_note

    assert missed_note(0, 40000, 1.0, 4) is None and missed_note(2000, 40000, 1.0, 4) is None
    assert missed_note(5, 0, 1.0, 1) is None
    assert missed_note(39591, 40000, 1.0, 4) == (
        "39591 of 40000 commands (99 %) missed the 1 s deadline, so those agents stood still: the agent processes "
        "could not keep up; 4 processes on one host each take every peer message, one process "
        "(--agents-per-proc N) costs less; a larger --cmd-deadline (and --phase-deadline) waits for them")
    assert missed_note(300, 1000, 0.5, 1) == (
        "300 of 1000 commands (30 %) missed the 0.5 s deadline, so those agents stood still: the agent processes "
        "could not keep up; a larger --cmd-deadline (and --phase-deadline) waits for them")
