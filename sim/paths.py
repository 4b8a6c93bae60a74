"""Where the shared reference data lives (benchmark instances, the paper, FACTS.md).

The checkout sits beside `shared/` (../shared from the project root). `PICO_SHARED_DIR`
overrides it for checkouts elsewhere.
"""
from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    env = os.environ.get("PICO_SHARED_DIR")
    for p in ([Path(env)] if env else []) + [ROOT.parent / "shared", Path("/work/shared")]:
        if p.is_dir():
            return p
    raise FileNotFoundError("no shared/ folder beside the checkout; set PICO_SHARED_DIR")


def benchmarks_dir() -> Path:
    """The paper's test instances in MovingAI format (pico-saved/<S>x<S>/<N>agents_density<D>/)."""
    return shared_dir() / "benchmarks" / "pico-saved"
