"""The house's floors: every import points down, and no module outgrows its room.

configs (the ground floor) imports nothing of the project; sim and bus import only configs;
learner and replay never import agents; sim and learner never import zenoh; a UAV process never
imports torch; no module of the product is over 500 lines.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PROJECT = ("configs", "sim", "bus", "learner", "replay", "agents")
ALLOWED = {  # package -> the project packages it may import
    "configs": set(),
    "sim": {"configs"},
    "bus": {"configs"},
    "learner": {"configs", "sim", "bus", "replay"},
    "replay": {"configs", "sim", "bus"},
    "agents": set(PROJECT),
}
MAX_LINES = 500


def imports(path: Path) -> set[str]:
    """Top-level names of every absolute import in a module, function-level ones included."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", PROJECT)
def test_imports_point_down(package: str) -> None:
    wrong = {
        str(p.relative_to(ROOT)): sorted(imports(p) & set(PROJECT) - ALLOWED[package] - {package})
        for p in modules(package)
    }
    assert not {k: v for k, v in wrong.items() if v}, wrong


@pytest.mark.parametrize("package", ["configs", "sim", "learner"])
def test_no_zenoh_below_the_bus(package: str) -> None:
    assert not [p for p in modules(package) if "zenoh" in imports(p)]


def test_a_uav_process_never_imports_torch() -> None:
    code = (
        "import sys, agents.uav, agents.cli.proc, learner.runtime.actor, learner.runtime.policy; "
        "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout[:500]


def test_no_module_over_500_lines() -> None:
    long = {
        str(p.relative_to(ROOT)): n
        for package in PROJECT
        for p in modules(package)
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES
    }
    assert not long, long


def test_policy_names_in_the_config_are_the_simulators() -> None:
    from configs.run import POLICY_NAMES, RESEARCH_POLICY_NAMES
    from sim.policies import POLICIES, RESEARCH_POLICIES

    assert tuple(POLICIES) == POLICY_NAMES
    assert tuple(RESEARCH_POLICIES) == RESEARCH_POLICY_NAMES
    assert not set(POLICIES) & set(RESEARCH_POLICIES)


def test_no_import_cycles() -> None:
    """No two modules import each other, directly or round a loop (lazy and TYPE_CHECKING
    imports included: a loop there is a loop in the design)."""
    names = {}
    for package in PROJECT:
        for p in modules(package):
            name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
            names[name.removesuffix(".__init__")] = p
    graph: dict[str, set[str]] = {m: set() for m in names}
    for m, p in names.items():
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            graph[m] |= {t for t in targets if t in names and t != m}
    loops = []
    for start in graph:  # a module that can reach itself is on a loop
        seen, todo = set(), list(graph[start])
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo += graph[m]
        if start in seen:
            loops.append(start)
    assert not loops, sorted(loops)


def test_one_budget_and_one_endpoint() -> None:
    """Bucket arithmetic (a ``refill``) and bit choice live in bus/budget.py alone; the one
    endpoint class is ``bus.node.Node`` and the one publisher ``bus.pubsub.Publisher``."""
    owners: dict[str, set[str]] = {"refill": set(), "choose_bits": set()}
    endpoints: set[str] = set()
    for package in (*PROJECT, "bench", "tests"):
        for path in modules(package):
            where = str(path.relative_to(ROOT))
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.FunctionDef) and node.name in owners:
                    owners[node.name].add(where)
                if isinstance(node, ast.ClassDef) and node.name in ("Node", "Bus", "Publisher"):
                    endpoints.add(f"{where}:{node.name}")
    assert owners == {"refill": {"bus/budget.py"}, "choose_bits": {"bus/budget.py"}}, owners
    assert endpoints == {"bus/node.py:Node", "bus/pubsub.py:Publisher"}, endpoints


def dotted_imports(path: Path) -> set[str]:
    """Full dotted names of every absolute import in a module, lazy ones included."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_the_uav_runtime_is_numpy_configs_bus_and_the_values() -> None:
    """``learner/runtime`` is what a UAV process imports: numpy, configs, the bus's budget
    arithmetic, the simulator's observation layout and values, and itself; never torch or the
    rest of ``learner``. (``policy.py`` may reach the value rule lazily, for ``hamrl eval``.)"""
    allowed = ("configs", "bus", "sim.env", "sim.obs", "sim.values", "learner.runtime")
    wrong = {}
    for p in modules("learner/runtime"):
        names = {n for n in dotted_imports(p) if n.split(".")[0] in PROJECT or n == "torch"}
        bad = {n for n in names if not n.startswith(allowed)} - {"sim.policies"}
        if bad:
            wrong[str(p.relative_to(ROOT))] = sorted(bad)
    assert not wrong, wrong


def test_the_values_never_import_the_policies() -> None:
    """``sim/values`` is what a UAV can compute itself: it must not lean on the planner or the
    reference policies (``sim/policies``), which read the whole state."""
    wrong = {
        str(p.relative_to(ROOT)): sorted(
            n for n in dotted_imports(p) if n.startswith("sim.policies")
        )
        for p in modules("sim/values")
    }
    assert not {k: v for k, v in wrong.items() if v}, wrong
