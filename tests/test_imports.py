"""Imports flow one way: sim uses neither torch nor rclpy; models no rclpy; msgs no torch."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _modules(pkg):
    for p in sorted((ROOT / pkg).rglob("*.py")):
        yield ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _loaded_after_import(mods):
    code = ("import sys, importlib\n"
            f"for m in {list(mods)!r}: importlib.import_module(m)\n"
            "print(' '.join(sorted({k.split('.')[0] for k in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return set(out.stdout.split())


@pytest.mark.parametrize("pkg,banned", [("sim", {"torch", "rclpy"}), ("models", {"rclpy"}),
                                        ("pico_msgs_py", {"torch"})])
def test_layering(pkg, banned):
    loaded = _loaded_after_import(_modules(pkg))
    assert not (loaded & banned), f"{pkg} pulls in {sorted(loaded & banned)}"


def test_sources_follow_the_layering():
    """A static check too, so that a lazy import inside a function can't hide a violation."""
    rules = {"sim": ("import torch", "from torch", "import rclpy", "from rclpy", "from models", "import models",
                     "from pico_ros", "import pico_ros", "from pico_msgs_py"),
             "models": ("import rclpy", "from rclpy", "from pico_ros", "import pico_ros", "from pico_msgs_py")}
    bad = []
    for pkg, banned in rules.items():
        for p in (ROOT / pkg).rglob("*.py"):
            for n, line in enumerate(p.read_text().splitlines(), 1):
                if line.strip().startswith(banned):
                    bad.append(f"{p.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not bad, "\n".join(bad)
