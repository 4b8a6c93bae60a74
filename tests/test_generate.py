"""The seeded instance generator and `pico gen`."""
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim import movingai as mai
from sim.distance import distance_maps
from sim.generate import (PICO_TRAIN, PRIMAL_TRAIN, GenConfig, _draw_density, _draw_side,
                          WarehouseLayout, connected_regions, draw_layout, generate, generate_warehouse,
                          draw_warehouse, place_agents, warehouse_grid)
from sim.commands.gen import instance_rng
from sim.instance import Instance


def reachable(grid, a, b) -> bool:
    """Independent of connected_regions: the BFS distance map to b."""
    return distance_maps(grid, [b])[0, a[0], a[1]] >= 0


def test_golden_instance_for_a_fixed_seed():
    inst = generate(GenConfig(size=6, density=0.25, n_agents=4), np.random.default_rng(7))
    expected_grid = [[0, 0, 0, 1, 0, 0],
                     [1, 0, 0, 0, 0, 0],
                     [0, 0, 0, 0, 0, 0],
                     [0, 0, 1, 1, 0, 1],
                     [1, 0, 0, 0, 0, 0],
                     [0, 1, 1, 1, 0, 1]]
    assert inst == Instance(np.array(expected_grid, bool), [[3, 0], [1, 4], [0, 0], [2, 2]],
                            [[0, 4], [2, 2], [1, 2], [4, 3]])
    assert inst.name == "gen-6x6-density0.250-4agents"
    assert inst.meta == {"size": 6, "density": 0.25}


def test_connected_regions_exact():
    grid = np.array([[0, 1, 0, 0],
                     [0, 1, 1, 0],
                     [1, 0, 1, 0]], bool)
    np.testing.assert_array_equal(connected_regions(grid), [[0, -1, 1, 1],
                                                            [0, -1, -1, 1],
                                                            [-1, 2, -1, 1]])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**63 - 1), side=st.integers(1, 16), density=st.floats(0.0, 0.6),
       fill=st.floats(0.0, 0.9))
def test_generated_instances_are_valid(seed, side, density, fill):
    n = max(1, int(fill * side * side))
    cfg = GenConfig(size=side, density=density, n_agents=n)
    try:
        inst = generate(cfg, np.random.default_rng(seed))
    except ValueError as e:
        assert "cannot fit" in str(e)
        # The failing draw really had too few free cells.
        rng = np.random.default_rng(seed)
        assert (rng.random((side, side)) >= density).sum() < n
        return
    assert inst.shape == (side, side) and inst.n_agents == n
    starts, goals = inst.starts.tolist(), inst.goals.tolist()
    assert len(set(map(tuple, starts))) == n, "starts distinct"
    assert len(set(map(tuple, goals))) == n, "goals distinct"
    for s, g in zip(starts, goals):
        assert not inst.grid[s[0], s[1]] and not inst.grid[g[0], g[1]]
        assert reachable(inst.grid, s, g)
    mai.check_agents(inst.grid, inst.starts, inst.goals, "gen", range(n))  # what the writer checks


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**63 - 1))
def test_determinism_by_seed(seed):
    cfg = GenConfig(size=20, density=0.2, n_agents=16)
    a = generate(cfg, np.random.default_rng(seed))
    assert a == generate(cfg, np.random.default_rng(seed))
    b = generate(cfg, np.random.default_rng(seed + 1))
    assert a != b
    # Distributions (size and density draws) are seeded too.
    primal = [generate(PRIMAL_TRAIN, np.random.default_rng(seed)) for _ in range(2)]
    assert primal[0] == primal[1]


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**63 - 1), density=st.floats(0.0, 0.7))
def test_density_within_tolerance_on_large_grids(seed, density):
    inst = generate(GenConfig(size=100, density=density, n_agents=1), np.random.default_rng(seed))
    sigma = np.sqrt(density * (1 - density) / inst.grid.size)
    assert abs(inst.density - density) <= 5 * sigma + 1e-12


def test_presets_match_the_primal_and_pico_code():
    assert PRIMAL_TRAIN == GenConfig(size=((10, .5), (40, .25), (70, .25)),
                                     density=("triangular", 0.0, 0.33, 0.5), n_agents=8)
    assert PICO_TRAIN == GenConfig(size=((10, .5), (15, .25), (20, .25)),
                                   density=("triangular", 0.0, 0.198, 0.3), n_agents=8)
    rng = np.random.default_rng(0)
    sides = Counter(_draw_side(PRIMAL_TRAIN, rng) for _ in range(4000))
    assert set(sides) == {10, 40, 70}
    assert abs(sides[10] / 4000 - 0.5) < 0.03 and abs(sides[70] / 4000 - 0.25) < 0.03
    dens = np.array([_draw_density(PICO_TRAIN, rng) for _ in range(4000)])
    assert dens.min() >= 0.0 and dens.max() <= 0.3
    assert abs(dens.mean() - (0 + 0.198 + 0.3) / 3) < 0.005  # triangular mean


def test_agents_that_cannot_fit():
    grid = np.ones((3, 3), bool)
    grid[0, :] = False
    with pytest.raises(ValueError, match="4 agents cannot fit on a 3x3 map with 3 free cells"):
        place_agents(grid, 4, np.random.default_rng(0))
    inst = place_agents(grid, 3, np.random.default_rng(0))  # exactly full: goals a permutation
    assert sorted(map(tuple, inst.goals.tolist())) == [(0, 0), (0, 1), (0, 2)]
    with pytest.raises(ValueError, match="17 agents cannot fit on a 4x4 map"):
        GenConfig(size=4, n_agents=17)


@pytest.mark.parametrize("kwargs", [
    dict(size=0), dict(density=1.0), dict(density=-0.1), dict(n_agents=0),
    dict(density=("uniform", 0, 0.1, 0.2)), dict(density=("triangular", 0.3, 0.2, 0.5)),
    dict(size=((10, 0.5), (20, 0.4))),
])
def test_bad_configs(kwargs):
    with pytest.raises(ValueError, match="GenConfig"):
        GenConfig(**kwargs)


def test_goals_stay_in_their_start_region():
    # Two rooms joined by nothing: every agent's goal must be in its own room.
    grid = np.zeros((5, 9), bool)
    grid[:, 4] = True
    for seed in range(20):
        inst = place_agents(grid, 8, np.random.default_rng(seed))
        assert ((inst.starts[:, 1] < 4) == (inst.goals[:, 1] < 4)).all()


# ------------------------------------------------------------------ pico gen

def gen(*argv):
    from pico_ros.cli import main
    return main(["gen", *argv])


def test_pico_gen_writes_the_pico_saved_layout(tmp_path, capsys):
    args = ["--size", "8", "--agents", "2", "5", "--density", "0", "0.2", "--count", "3", "--seed", "4"]
    assert gen("--out", str(tmp_path / "a"), *args) == 0
    assert "wrote 12 instances (24 files) in 4 cells" in capsys.readouterr().out
    root = tmp_path / "a"
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    assert len(files) == 24
    assert files[:6] == [f"8x8/2agents_density0.2/id0{k}.{ext}" for k in range(3) for ext in ("map", "scen")]
    assert "8x8/5agents_density0/id02.scen" in files
    pairs = mai.find_instances(tmp_path / "a")
    assert len(pairs) == 12
    for m, s in pairs:
        inst = mai.load_instance(m, s)
        assert inst.shape == (8, 8) and inst.n_agents == int(s.parent.name.split("agents")[0])

    # Same seed -> the same bytes; a different seed -> different instances.
    assert gen("--out", str(tmp_path / "b"), *args) == 0
    assert gen("--out", str(tmp_path / "c"), *args[:-1], "5") == 0
    cell = "8x8/5agents_density0.2/id01.scen"
    assert (tmp_path / "a" / cell).read_bytes() == (tmp_path / "b" / cell).read_bytes()
    assert (tmp_path / "a" / cell).read_bytes() != (tmp_path / "c" / cell).read_bytes()

    # An instance does not depend on which other cells were generated with it.
    assert gen("--out", str(tmp_path / "d"), "--size", "8", "--agents", "5", "--density", "0.2",
               "--count", "2", "--seed", "4") == 0
    assert (tmp_path / "a" / cell).read_bytes() == (tmp_path / "d" / cell).read_bytes()

    # Existing files are kept unless --force.
    assert gen("--out", str(tmp_path / "a"), *args) == 1
    assert "exists (use --force to overwrite)" in capsys.readouterr().err
    assert gen("--out", str(tmp_path / "a"), *args, "--force") == 0


def test_pico_gen_rejects_impossible_cells(tmp_path, capsys):
    assert gen("--out", str(tmp_path), "--size", "3", "--agents", "10", "--count", "1") == 2
    assert "10 agents cannot fit on a 3x3 map" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_warehouse_grid_exact():
    g = warehouse_grid(8, 12, WarehouseLayout(shelf_len=3, shelf_rows=2, aisle=1, gap=1, margin=1))
    rows = ["".join("@" if x else "." for x in r) for r in g]
    # 2 x 2 blocks fit inside the margin; the spare cells split left 2 / right 3, top 1 / bottom 2
    assert rows == ["............",
                    "..@@@.@@@...",
                    "..@@@.@@@...",
                    "............",
                    "..@@@.@@@...",
                    "..@@@.@@@...",
                    "............",
                    "............"]


def test_warehouse_grid_centres_the_blocks_and_rejects_bad_layouts():
    g = warehouse_grid(12, 20, WarehouseLayout(shelf_len=3, shelf_rows=2, aisle=1, gap=1, margin=2))
    assert int(g.sum()) == 3 * 4 * 6  # 3 rows of 4 blocks of 3x2
    assert not g[:2].any() and not g[-2:].any() and not g[:, :2].any() and not g[:, -3:].any()
    assert not warehouse_grid(3, 3, WarehouseLayout(margin=2)).any()  # no block fits
    with pytest.raises(ValueError, match="aisle must be >= 1"):
        WarehouseLayout(aisle=0)
    with pytest.raises(ValueError, match="at least 1x1"):
        warehouse_grid(0, 5, WarehouseLayout())


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), h=st.integers(4, 40), w=st.integers(4, 60))
def test_warehouse_floors_are_connected_and_deterministic(seed, h, w):
    layout = draw_layout(np.random.default_rng(seed))
    g = warehouse_grid(h, w, layout)
    labels = connected_regions(g)
    assert set(np.unique(labels[~g]).tolist()) == {0}  # one region: every free cell reachable
    free = int((~g).sum())
    n = max(1, free // 3)
    a = generate_warehouse(h, w, n, np.random.default_rng(seed))
    b = generate_warehouse(h, w, n, np.random.default_rng(seed))
    assert a.name == b.name and (a.grid == b.grid).all() and (a.starts == b.starts).all() and (a.goals == b.goals).all()
    assert not a.grid[tuple(a.starts.T)].any() and not a.grid[tuple(a.goals.T)].any()
    assert len({tuple(s) for s in a.starts}) == n and len({tuple(x) for x in a.goals}) == n


def test_pico_gen_writes_warehouse_floors(tmp_path, capsys):
    args = ["--layout", "warehouse", "--size", "12", "--agents", "10", "--count", "2", "--seed", "3"]
    assert gen("--out", str(tmp_path / "a"), *args) == 0
    assert gen("--out", str(tmp_path / "b"), *args) == 0
    pairs = mai.find_instances(tmp_path / "a")
    assert [s.relative_to(tmp_path / "a").as_posix() for _, s in pairs] == [
        "12rows/10agents_warehouse/id00.scen", "12rows/10agents_warehouse/id01.scen"]
    for m, s in pairs:
        inst = mai.load_instance(m, s)
        rng = instance_rng(3, 12, 10, None, int(s.stem[2:]))
        want = draw_warehouse(12, 10, rng)
        assert (inst.grid == want.grid).all() and (inst.starts == want.starts).all() and inst.n_agents == 10
        assert (s.read_bytes() == (tmp_path / "b" / s.relative_to(tmp_path / "a")).read_bytes())
    capsys.readouterr()
    assert gen("--out", str(tmp_path / "c"), "--layout", "warehouse", "--size", "6", "--agents", "40",
               "--count", "1") == 1
    assert "40 agents cannot fit on the warehouse-6x" in capsys.readouterr().err
