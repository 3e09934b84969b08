"""No module of shoal_agents imports another's private names (every ``import`` statement counts,
those inside functions too). Their floors and cycles: ``tests/layers.py``."""

from __future__ import annotations

import ast
from pathlib import Path

import shoal_agents

ROOT = Path(shoal_agents.__file__).parent


def _module(path: Path) -> str:
    parts = ["shoal_agents", *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, dict[str, set[str]]]:
    """{module: {imported shoal_agents module: names it takes}}."""
    modules = {_module(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, dict[str, set[str]]] = {m: {} for m in modules}
    for mod, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = {a.name for a in node.names}
                if node.module in modules:
                    graph[mod].setdefault(node.module, set()).update(
                        n for n in names if f"{node.module}.{n}" not in modules
                    )
                graph[mod].update({f"{node.module}.{n}": set() for n in names
                                   if f"{node.module}.{n}" in modules})  # fmt: skip
            elif isinstance(node, ast.Import):
                graph[mod].update({a.name: set() for a in node.names if a.name in modules})
    # The package's PEP 562 __getattr__ imports its lazy names' modules.
    for target in set(shoal_agents._LAZY.values()):
        graph["shoal_agents"][f"shoal_agents.{target}"] = set()
    return graph


def test_no_module_takes_another_modules_private_names() -> None:
    taken = [(mod, dep, name) for mod, deps in _imports().items() for dep, names in deps.items()
             for name in names if name.startswith("_") and not name.startswith("__")]  # fmt: skip
    assert taken == []
