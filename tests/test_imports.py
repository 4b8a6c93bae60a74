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


# --- the import graph, as the sources write it (lazy imports inside functions included) ---------

PACKAGES = ("sim", "models", "pico_ros", "pico_msgs_py")
MODULE_RE = r"(%s)(\.\w+)+(:\w+)?" % "|".join(PACKAGES)


def _project_modules() -> dict[str, Path]:
    return {m: ROOT / (m.replace(".", "/") + ".py") if (ROOT / (m.replace(".", "/") + ".py")).exists()
            else ROOT / m.replace(".", "/") / "__init__.py"
            for pkg in PACKAGES for m in _modules(pkg)}


def _imports(module: str, path: Path, known) -> set[str]:
    """The project modules `module` imports anywhere in its source (`from a import b` counts as
    a.b when that is a module, else as a)."""
    import ast

    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for n in names:
            while n and n not in known:
                n = n.rpartition(".")[0]
            if n and n != module and not known[n].name == "__init__.py":
                out.add(n)
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    known = _project_modules()
    graph = {m: _imports(m, p, known) for m, p in known.items()}
    assert graph["pico_ros.agent_host"] >= {"pico_ros.agent_node", "pico_ros.params"}  # the scan sees imports
    assert not _cycles(graph), f"import cycles: {_cycles(graph)}"


def test_the_cycle_check_can_fail():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_named_in_a_string():
    """An import by name (importlib, "module:function" registries) is an arrow the checks above
    cannot see: every module reference must be a real import. Allowed: `python -m module` in a
    child process's argv (a process boundary, not an import)."""
    import ast
    import re

    known = _project_modules()

    def names_module(text: str) -> bool:
        return bool(re.fullmatch(MODULE_RE, text)) and text.split(":")[0] in known

    bad = []
    for m, path in known.items():
        tree = ast.parse(path.read_text())
        launched = {id(b) for node in ast.walk(tree) if isinstance(node, (ast.List, ast.Tuple))
                    for a, b in zip(node.elts, node.elts[1:])
                    if isinstance(a, ast.Constant) and a.value == "-m"}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and names_module(node.value) \
                    and id(node) not in launched:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.value!r}")
    assert not bad, "module names in strings:\n" + "\n".join(bad)
    assert names_module("models.policy:make_planner") and names_module("pico_ros.sim_node")
    assert not names_module("sim.json") and not names_module("sim.settings.Settings holds them")


def test_the_agent_protocol_runs_without_rclpy():
    """The protocol (and its config) is plain Python; only the node adapters import rclpy."""
    loaded = _loaded_after_import(["pico_ros.agent_protocol", "pico_ros.params", "pico_ros.batching"])
    assert "rclpy" not in loaded
    src = (ROOT / "pico_ros" / "agent_protocol.py").read_text()
    assert "import rclpy" not in src and "from rclpy" not in src
