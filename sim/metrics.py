"""Episode metrics exactly as the paper's Table I / the official harness count them (FACTS 1).

CA  collisions with agents            CO  collisions with obstacles
OOB moves off the map (the official code counts them only in a total)
SR  100 if all agents stood on their goals at the same time within the limit, else 0
MS  makespan: steps until success, max_steps on failure
CR  CA / MS
TM  attempted non-stay actions (failed ones included, as the official code counts)
moves  executed moves;  SOC  sum of costs: per agent the step after which it stayed on its goal
       for good (MS for an agent not on its goal at the end)
VC SW NM  vertex conflicts, swaps and near-misses of the executed trajectory (sim.occupancy),
       in the records of an env that keeps its trajectory; averaged like the others where present
"""
from __future__ import annotations

import numpy as np

FIELDS = ("CA", "CO", "OOB", "SR", "MS", "CR", "TM", "moves", "SOC")
SAFETY_FIELDS = ("VC", "SW", "NM")


def episode_record(ca, co, oob, success, makespan, tm, moves, soc, **extra) -> dict:
    rec = {
        "CA": int(ca), "CO": int(co), "OOB": int(oob), "SR": 100.0 if success else 0.0,
        "MS": int(makespan), "CR": float(ca) / max(int(makespan), 1), "TM": int(tm),
        "moves": int(moves), "SOC": int(soc),
    }
    rec.update(extra)
    return rec


def aggregate(records: list[dict]) -> dict:
    """Mean of each metric over the episodes of one suite cell."""
    out = {"episodes": len(records)}
    for f in FIELDS:
        out[f] = float(np.mean([r[f] for r in records])) if records else float("nan")
    for f in SAFETY_FIELDS:
        if records and all(f in r for r in records):
            out[f] = float(np.mean([r[f] for r in records]))
    return out
