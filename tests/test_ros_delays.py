"""`pico run --delay-prob P --delay-max K --loss P` through the real nodes: the sim's moves start
late (sim/delays.py, as in `pico eval`), the agents lose peer messages and fall back on their
deadlines, and the results hold the physical safety metrics and each agent's cell occupancy in
seconds of sim time, consistent with the occupancy validator."""
from __future__ import annotations

import json
import sys

from conftest_ros import ros_domain, ros_environ, ros_launch  # noqa: F401
from sim.occupancy import overlaps
from sim.paths import benchmarks_dir

import pytest


@pytest.mark.parametrize("push", [False, True], ids=["fleet", "push"])
def test_pico_run_with_delays_and_loss(ros_launch, tmp_path, push):
    """With push too: an agent in a late move announces only staying, a lost push is planned as
    its sender staying at its beacon's cell (timeout_push), and nothing collides."""
    m = benchmarks_dir() / "20x20" / "8agents_density0.1" / "id00.map"
    if not m.exists():
        pytest.skip(f"benchmark instance {m} not available")
    out = tmp_path / "run.json"
    run = ros_launch([sys.executable, "-m", "pico_ros.cli", "run", "--map", str(m), "--procs", "2",
                      "--max-steps", "40", "--delay-prob", "0.2", "--delay-max", "3", "--loss", "0.05",
                      "--json", str(out), "--gif", "", "--logs", str(tmp_path / "logs"), "--timeout", "150",
                      "--phase-deadline", "0.3", "--cmd-deadline", "10"] + (["--push"] if push else []), "pico_run")
    assert run.wait(180) == 0, run.log()
    res = json.loads(out.read_text())
    assert (res["ros"]["delay_prob"], res["ros"]["delay_max"]) == (0.2, 3)
    assert res["ros"]["lost_peer_messages"] > 0 and res["ros"]["agent_fallbacks"]
    assert res["overrides"] == ({"push": True} if push else {})
    assert (res["ros"]["agent_fallbacks"].get("timeout_push", 0) > 0) == push
    cell = res["cells"][0]
    assert {"VC", "SW", "NM"} <= set(cell)
    rec = cell["records"][0]
    first, last = rec["ros"]["first_tick"], rec["ros"]["last_tick"]
    assert len(rec["occupancy"]) == 8
    for held, path in zip(rec["occupancy"], rec["paths"]):
        assert held[0][:3] == [*path[0], first] and held[-1][3] == last  # sim seconds, first to last tick
        assert [iv[:2] for iv in held] == [p for k, p in enumerate(path) if k == 0 or p != path[k - 1]]
    assert bool(overlaps(rec["occupancy"])) == bool(rec["VC"] + rec["SW"] + rec["NM"])
    # safe execution is on with delays: the agents enter only cells they hold
    assert (rec["VC"], rec["SW"], rec["NM"]) == (0, 0, 0) and overlaps(rec["occupancy"]) == []
    assert res["ros"]["held_moves"] > 0
    assert "VC" in run.log() and "SW" in run.log()  # the table shows them
