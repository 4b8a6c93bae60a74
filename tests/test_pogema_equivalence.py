"""Independent check: our `pico` rules step exactly like pogema 1.4's `priority` rules.

pogema lives in its own venv (.venv-pogema, made by `make test`/`make pogema-venv`) because it
pins numpy <= 1.26.4; the benchmark's worker script runs there.
"""
from pathlib import Path

import numpy as np
import pytest

from sim.benchmarks.sim import _ours, _pogema
from sim.evaluate import load_suite
from sim.paths import benchmarks_dir

ROOT = Path(__file__).resolve().parents[1]
POGEMA = ROOT / ".venv-pogema" / "bin" / "python"
BENCH = benchmarks_dir() / "20x20"


@pytest.mark.skipif(not POGEMA.exists(), reason="run `make pogema-venv` (make test does)")
@pytest.mark.parametrize("cell", ["16agents_density0.3", "64agents_density0"])
def test_pico_rules_equal_pogema_priority(cell):
    suite = [i for _, i in load_suite(BENCH / cell, limit_per_cell=5)]
    rng = np.random.default_rng(7)
    # Mostly moves, many of them blocked, so the collision handling is exercised.
    actions = rng.integers(0, 5, size=(40, len(suite), suite[0].n_agents))
    for steps in (1, 40):
        _, ours = _ours(suite, actions[:steps])
        _, theirs = _pogema(str(POGEMA), suite, actions[:steps])
        assert np.array_equal(ours, theirs)
