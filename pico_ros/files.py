"""The files the ROS processes write (the sim's results, the agents' stats)."""
from __future__ import annotations

import json
import os
from pathlib import Path


def write_json(path: str, obj) -> None:
    """Write-then-rename, so a reader (or a crash) never sees half a file."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, p)


def mark_ready(path) -> None:
    """Touch `path` (if any): the process's DDS participant exists (rclpy makes it at init)."""
    if path:
        Path(str(path)).touch()
