"""MovingAI .map/.scen: exact parse of a hand-made file, round trip, every parse error, pico-saved."""
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim import movingai as mai
from sim.generate import GenConfig, generate
from sim.instance import Instance

# 4 rows x 5 columns. T is a tree (obstacle), G and S are passable. Three regions: the left one,
# the top right one, and the single cell (row 3, col 4).
TINY_MAP = """type octile
height 4
width 5
map
..@..
.T@G.
..@@@
@S.@.
"""
# agent 0: (x0,y0) -> (x2,y3), 5 steps; agent 1: (x4,y0) -> (x3,y1), 2 steps; agent 2 starts on its goal.
TINY_SCEN = (
    "version 1\n"
    "0\ttiny.map\t5\t4\t0\t0\t2\t3\t5\n"
    "0\ttiny.map\t5\t4\t4\t0\t3\t1\t2\n"
    "0\ttiny.map\t5\t4\t1\t3\t1\t3\t0\n"
)
TINY_GRID = np.array(
    [
        [0, 0, 1, 0, 0],
        [0, 1, 1, 0, 0],
        [0, 0, 1, 1, 1],
        [1, 0, 0, 1, 0],
    ],
    dtype=bool,
)

PICO_SAVED = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "pico-saved"


def write_pair(tmp_path, map_text=TINY_MAP, scen_text=TINY_SCEN, map_name="tiny.map"):
    m, s = tmp_path / map_name, tmp_path / "tiny.scen"
    m.write_text(map_text)
    s.write_text(scen_text)
    return m, s


def test_tiny_files_parse_to_exact_values(tmp_path):
    m, s = write_pair(tmp_path)
    np.testing.assert_array_equal(mai.read_map(m), TINY_GRID)
    starts, goals, map_name, lengths = mai.read_scen(s)
    np.testing.assert_array_equal(starts, [[0, 0], [0, 4], [3, 1]])  # (row, col) = (y, x)
    np.testing.assert_array_equal(goals, [[3, 2], [1, 3], [3, 1]])
    assert starts.dtype == np.int64 and map_name == "tiny.map"
    np.testing.assert_array_equal(lengths, [5.0, 2.0, 0.0])

    inst = mai.load_instance(m, s)
    assert inst == Instance(TINY_GRID, [[0, 0], [0, 4], [3, 1]], [[3, 2], [1, 3], [3, 1]])
    assert inst.name == str(s) and inst.meta["map"] == str(m)
    np.testing.assert_array_equal(mai.optimal_lengths(inst), [5, 2, 0])
    assert mai.load_instance(m, s, n_agents=2).n_agents == 2
    with pytest.raises(ValueError, match="asked for 4 agents, the scen has 3"):
        mai.load_instance(m, s, n_agents=4)


def test_write_reproduces_the_tiny_files_byte_for_byte(tmp_path):
    m, s = write_pair(tmp_path)
    inst = mai.load_instance(m, s)
    assert mai.format_scen(inst, "tiny.map") == TINY_SCEN
    # The writer spells every obstacle '@' and every free cell '.'.
    assert mai.format_map(inst.grid) == TINY_MAP.replace("T", "@").replace("G", ".").replace("S", ".")
    out_map, out_scen = mai.save_instance(inst, tmp_path / "out", "id07")
    assert (out_map.name, out_scen.name) == ("id07.map", "id07.scen")
    assert out_scen.read_text() == TINY_SCEN.replace("tiny.map", "id07.map")
    assert mai.load_instance(out_map, out_scen) == inst


def test_terrain_characters():
    grid = mai.parse_map("type octile\nheight 1\nwidth 7\nmap\n.GS@OTW\n")
    np.testing.assert_array_equal(grid, [[0, 0, 0, 1, 1, 1, 1]])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), side=st.integers(1, 12), density=st.floats(0.0, 0.4))
def test_round_trip_of_generated_instances(tmp_path_factory, seed, side, density):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, side * side // 2 + 2))
    try:
        inst = generate(GenConfig(size=side, density=density, n_agents=n), rng)
    except ValueError:
        return  # too many agents for this draw; the generator tests cover that error
    m, s = mai.save_instance(inst, tmp_path_factory.mktemp("rt"), "id00")
    back = mai.load_instance(m, s)
    assert back == inst
    np.testing.assert_array_equal(back.meta["optimal_lengths"], mai.optimal_lengths(inst))
    assert (back.meta["optimal_lengths"] >= np.abs(inst.starts - inst.goals).sum(1)).all()


def _edit_line(text, line, new):
    lines = text.splitlines()
    lines[line - 1] = new
    return "\n".join(lines) + "\n"


def _drop_line(text, line):
    lines = text.splitlines()
    del lines[line - 1]
    return "\n".join(lines) + "\n"


def _agent(sx, sy, gx, gy, w=5, h=4, name="tiny.map"):
    return f"0\t{name}\t{w}\t{h}\t{sx}\t{sy}\t{gx}\t{gy}\t0"


MAP_ERRORS = [
    ("map type", _edit_line(TINY_MAP, 1, "type grid"), mai.HeaderError, 1),
    ("height key", _edit_line(TINY_MAP, 2, "heigth 4"), mai.HeaderError, 2),
    ("width value", _edit_line(TINY_MAP, 3, "width five"), mai.HeaderError, 3),
    ("zero height", _edit_line(TINY_MAP, 2, "height 0"), mai.HeaderError, 2),
    ("no map line", _edit_line(TINY_MAP, 4, "..@.."), mai.HeaderError, 4),
    ("empty file", "", mai.HeaderError, 1),
    ("missing row", _drop_line(TINY_MAP, 8), mai.DimensionError, 8),
    ("extra row", TINY_MAP + ".....\n", mai.DimensionError, 9),
    ("short row", _edit_line(TINY_MAP, 6, ".T@G"), mai.DimensionError, 6),
    ("long row", _edit_line(TINY_MAP, 7, "..@@@."), mai.DimensionError, 7),
    ("unknown char", _edit_line(TINY_MAP, 6, ".T@X."), mai.CellCharError, 6),
]

SCEN_ERRORS = [
    ("version", _edit_line(TINY_SCEN, 1, "version 2"), mai.HeaderError, 1),
    ("no version", TINY_SCEN.split("\n", 1)[1], mai.HeaderError, 1),
    ("8 fields", _edit_line(TINY_SCEN, 3, "0\ttiny.map\t5\t4\t4\t0\t3\t1"), mai.ScenLineError, 3),
    ("non-number", _edit_line(TINY_SCEN, 2, _agent(0, 0, "a", 3)), mai.ScenLineError, 2),
    ("other map", _edit_line(TINY_SCEN, 3, _agent(4, 0, 3, 1, name="x.map")), mai.ScenLineError, 3),
    ("no agents", "version 1\n", mai.ScenLineError, 2),
    ("x out of range", _edit_line(TINY_SCEN, 3, _agent(5, 0, 3, 1)), mai.OutOfRangeError, 3),
    ("negative y", _edit_line(TINY_SCEN, 4, _agent(1, 3, 1, -1)), mai.OutOfRangeError, 4),
    ("scen size vs map", TINY_SCEN.replace("\t5\t4\t", "\t6\t4\t"), mai.DimensionError, 2),
    ("size changes", _edit_line(TINY_SCEN, 4, _agent(1, 3, 1, 3, w=6)), mai.DimensionError, 4),
    ("start on obstacle", _edit_line(TINY_SCEN, 3, _agent(2, 0, 3, 1)), mai.OnObstacleError, 3),
    ("goal on tree", _edit_line(TINY_SCEN, 2, _agent(0, 0, 1, 1)), mai.OnObstacleError, 2),
    ("duplicate start", _edit_line(TINY_SCEN, 4, _agent(4, 0, 0, 1)), mai.DuplicateStartError, 4),
    ("duplicate goal", _edit_line(TINY_SCEN, 4, _agent(1, 3, 2, 3)), mai.DuplicateGoalError, 4),
    ("unreachable", _edit_line(TINY_SCEN, 2, _agent(0, 0, 4, 3)), mai.UnreachableGoalError, 2),
]


@pytest.mark.parametrize("case,map_text,scen_text,error,line",
                         [(c, t, TINY_SCEN, e, n) for c, t, e, n in MAP_ERRORS]
                         + [(c, TINY_MAP, t, e, n) for c, t, e, n in SCEN_ERRORS])
def test_each_parse_error_has_its_class_file_and_line(tmp_path, case, map_text, scen_text, error, line):
    m, s = write_pair(tmp_path, map_text, scen_text)
    bad_file = m if map_text is not TINY_MAP else s
    with pytest.raises(error) as info:
        mai.load_instance(m, s)
    assert type(info.value) is error, case
    assert isinstance(info.value, mai.InstanceError) and isinstance(info.value, ValueError)
    assert info.value.line == line and info.value.path == str(bad_file)
    assert str(info.value).startswith(f"{bad_file}:{line}: ")


def test_map_file_name_must_match_the_scen(tmp_path):
    m, s = write_pair(tmp_path, map_name="other.map")
    with pytest.raises(mai.ScenLineError, match=r"tiny.scen:2: scen is for map 'tiny.map', not 'other.map'"):
        mai.load_instance(m, s)


def test_only_the_requested_agents_are_checked(tmp_path):
    m, s = write_pair(tmp_path, scen_text=_edit_line(TINY_SCEN, 4, _agent(1, 3, 2, 3)))
    assert mai.load_instance(m, s, n_agents=2).n_agents == 2
    with pytest.raises(mai.DuplicateGoalError, match="agent 2 goal .* is also agent 0's"):
        mai.load_instance(m, s, n_agents=3)


def test_writer_refuses_invalid_instances(tmp_path):
    inst = Instance(TINY_GRID, [[0, 0], [0, 3]], [[3, 2], [3, 4]])  # agent 1 cannot reach its goal
    with pytest.raises(mai.UnreachableGoalError) as info:
        mai.write_scen(tmp_path / "bad.scen", inst, "tiny.map")
    assert info.value.line == 3  # the line agent 1 would have had
    assert not (tmp_path / "bad.scen").exists()


@pytest.mark.skipif(not PICO_SAVED.is_dir(), reason="pico-saved benchmarks not present")
def test_pico_saved_instances_load():
    """Every 20x20 cell (ids 00-09; all 2400 load in ~3 s), and the first instance of every other cell."""
    pairs = mai.find_instances(PICO_SAVED / "20x20")
    sample = [p for p in pairs if p[1].stem < "id10"]
    for size in ("10x10", "40x40", "80x80", "160x160"):
        sample += [p for p in mai.find_instances(PICO_SAVED / size) if p[1].stem == "id00"]
    assert len(pairs) == 2400 and len(sample) > 240
    for m, s in sample:
        inst = mai.load_instance(m, s)
        cell = s.parent.name  # e.g. 16agents_density0.1
        assert inst.n_agents == int(cell.split("agents")[0])
        assert inst.shape[0] == inst.shape[1] == int(s.parent.parent.name.split("x")[0])
    m, s = PICO_SAVED / "20x20/8agents_density0.1/id00.map", PICO_SAVED / "20x20/8agents_density0.1/id00.scen"
    inst = mai.load_instance(m, s)
    # First agent line: 0 id00.map 20 20 3 3 8 10 12 -> start (row 3, col 3), goal (row 10, col 8).
    assert inst.starts[0].tolist() == [3, 3] and inst.goals[0].tolist() == [10, 8]
    assert int(inst.grid.sum()) == 41
    np.testing.assert_array_equal(mai.optimal_lengths(inst), inst.meta["optimal_lengths"])
