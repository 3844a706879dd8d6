"""rlcore's layering: what it imports, statically and at run time."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RLCORE = sorted((ROOT / "rlcore").glob("*.py"))


def _module(path: Path) -> str:
    return "rlcore" if path.stem == "__init__" else f"rlcore.{path.stem}"


def _imports(path: Path):
    """(imported module, imported names) for every import statement, at any depth."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, []
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            yield node.module or "", [alias.name for alias in node.names]


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_rlcore_imports_nothing_of_the_project_outside_it():
    """Bug caught: rlcore reaching into envs/experiments/benchmarks again (e.g. an
    `import envs` to register ids), which ties the library to this project's envs."""
    bad = [
        f"{_module(p)} imports {target}"
        for p in RLCORE
        for target, _ in _imports(p)
        if target.split(".")[0] in ("envs", "experiments", "benchmarks")
    ]
    assert bad == []


def test_no_private_names_across_rlcore_modules():
    """Bug caught: a module using another's private helper (as ddpg/dqn did with
    agent._space_text), a contract no one documents."""
    bad = [
        f"{_module(p)} imports {target}.{name}"
        for p in RLCORE
        for target, names in _imports(p)
        for name in names
        if target.startswith("rlcore") and target != _module(p)
        and name.startswith("_") and not name.startswith("__")
    ]  # fmt: skip
    assert bad == []


def test_no_import_cycle_inside_rlcore():
    """Bug caught: two rlcore modules importing each other, even inside a function (as
    agent and checkpoint did), which forces function-local imports and hides the order."""
    modules = {_module(p) for p in RLCORE}
    graph = {}
    for p in RLCORE:
        edges = set()
        for target, names in _imports(p):
            edges |= {f"{target}.{n}" for n in names if f"{target}.{n}" in modules}
            if target in modules:
                edges.add(target)
        graph[_module(p)] = edges - {"rlcore", _module(p)}  # edges to the package: fine
    cycles = []

    def visit(node, path):
        for nxt in sorted(graph[node]):
            if nxt in path:
                cycles.append(" -> ".join([*path[path.index(nxt) :], nxt]))
            elif len(path) < len(graph):
                visit(nxt, [*path, nxt])

    for m in sorted(graph):
        visit(m, [m])
    assert cycles == []


def test_stats_and_report_do_not_import_torch():
    """Bug caught: an eager import in rlcore/__init__.py pulling torch (seconds) into
    processes that only aggregate results, such as experiments.report."""
    done = _run(
        "import sys, rlcore.stats, experiments.report; "
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    assert done.returncode == 0, done.stderr


def test_rlcore_trains_and_loads_without_envs(tmp_path):
    """Bug caught: rlcore importing the project's `envs` package behind the user's back."""
    done = _run(
        "import sys, rlcore\n"
        "agent = rlcore.DQN('CartPole-v1', seed=0, learning_starts=10, hidden=(8,))\n"
        f"agent.learn(20); rlcore.load(agent.save(r'{tmp_path}/a.pt'))\n"
        "assert 'envs' not in sys.modules, 'envs imported'\n"
    )
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("call", ["rlcore.DQN('rlcore/Chain-v0')", "rlcore.load(PATH)"])
def test_unregistered_rlcore_id_says_import_envs(call, tmp_path):
    """Bug caught: without the implicit `import envs`, an rlcore/... id fails with
    Gymnasium's bare "Namespace rlcore not found" and no hint of the fix."""
    import envs  # noqa: F401  (registers the rlcore/... ids in this process)
    from rlcore import DQN

    path = DQN("rlcore/Chain-v0", seed=0, hidden=(4,)).save(tmp_path / "chain.pt")
    done = _run(f"import rlcore; PATH = r'{path}'; {call}")
    assert done.returncode != 0
    assert "import envs" in done.stderr.strip().splitlines()[-1], done.stderr
    ok = _run(f"import envs, rlcore; PATH = r'{path}'; {call}")  # the fix, as the hint says
    assert ok.returncode == 0, ok.stderr
