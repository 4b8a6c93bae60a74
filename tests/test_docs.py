"""The README is a manual that cannot drift: its generated tables are today's, every `pico` command
it quotes parses with today's flags (and settings), its links lead somewhere, the diagram shows
every topic."""
from __future__ import annotations

import argparse
import importlib.util
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
# Linked from the README, written by other work in progress: the lead removes an entry when it lands.
PENDING: set[str] = set()


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _code_lines(text: str) -> list[str]:
    """The lines of the ```bash blocks, continuation lines joined."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        out += block.replace("\\\n", " ").splitlines()
    return out


def pico_commands(text: str) -> list[list[str]]:
    cmds = []
    for line in _code_lines(text):
        if line.split()[:1] in (["pico"], [".venv/bin/pico"]):
            cmds.append(shlex.split(line, comments=True)[1:])
    return cmds


def test_readme_is_short():
    assert len(README.read_text().splitlines()) <= 200


def test_readme_holds_the_generated_tables():
    """Regenerate with `.venv/bin/python docs/readme_tables.py` and paste when this fails."""
    tables = _load(ROOT / "docs" / "readme_tables.py")
    text = README.read_text()
    assert tables.settings_table() in text
    assert tables.results_table() in text
    assert tables.RESULTS_COMMAND in text
    assert tables.ablation_line() in text


def test_every_pico_command_in_the_readme_parses_with_todays_flags():
    from models.planners import register
    from pico_ros.cli import COMMANDS
    from sim import settings

    register()  # as `pico` does: the learned planners are choices of --planner
    cmds = pico_commands(README.read_text())
    assert len(cmds) >= 10 and {c[0] for c in cmds} >= {"run", "eval", "replay", "gen"}
    for argv in cmds:
        assert argv[0] in COMMANDS, argv
        p = argparse.ArgumentParser(prog=f"pico {argv[0]}", exit_on_error=False)
        COMMANDS[argv[0]].add_arguments(p)
        try:
            args = p.parse_args(argv[1:])
        except (argparse.ArgumentError, SystemExit) as e:
            pytest.fail(f"README: `pico {' '.join(argv)}` does not parse: {e}")
        if hasattr(args, "preset"):
            settings.from_args(args)  # SettingsError for a combination the settings refuse


def test_the_parse_check_can_fail():
    assert pico_commands("```bash\npico run --shield 3   # old flag\n```\n") == [["run", "--shield", "3"]]
    from pico_ros.cli import COMMANDS

    p = argparse.ArgumentParser(exit_on_error=False)
    COMMANDS["run"].add_arguments(p)
    with pytest.raises((argparse.ArgumentError, SystemExit)):
        p.parse_args(["--shield", "3"])


def test_links_lead_somewhere():
    for doc in [README, *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)", doc.read_text()):
            if "://" in target:
                continue
            rel = (doc.parent / target).resolve().relative_to(ROOT).as_posix()
            assert (ROOT / rel).exists() or rel in PENDING, f"{doc.name}: link to {target} leads nowhere"


def test_the_diagram_shows_every_topic():
    from pico_msgs_py import topics

    diagram = _load(ROOT / "docs" / "draw_diagram.py")
    assert diagram.topics_drawn() >= {t.name for t in topics.TOPICS}
    assert (ROOT / "docs" / "processes.png").stat().st_size > 10_000


def test_the_graph_api_snippet_runs(ros_environ):
    """The README's stand-in for `ros2 topic list -t` without ros2cli."""
    (code,) = re.findall(r'python -c "\n(.*?)"\n', README.read_text(), re.S)
    p = subprocess.run([sys.executable, "-c", code], env=dict(ros_environ), capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    assert "/rosout rcl_interfaces/msg/Log" in p.stdout
