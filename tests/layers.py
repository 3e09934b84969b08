"""Shoal's module graphs, their cycles and their floors (stdlib only).

    python tests/layers.py              # a text summary of every package, then the rules
    python tests/layers.py --check      # exit 1 on a cycle, an upward edge, an unmapped module
                                        # or a broken cross-package rule
    python tests/layers.py --mermaid    # one Mermaid `graph TD` per package, floors as subgraphs
                                        # (ARCHITECTURE.md's graphs are this output)
    python tests/layers.py --package rust/core --check    # one package (and its rules) only

Four packages are parsed, each its own graph:

- ``rust/core`` (``rust/core/src``) and ``rust/python`` (``rust/python/src``): every file is a
  module (``foo.rs`` → ``foo``, ``dir/mod.rs`` → ``dir``, ``dir/x.rs`` → ``dir::x``, ``lib.rs``
  → ``lib``). An edge for every ``crate::a::b`` path in code — ``use`` statements, grouped
  ones (``use crate::{a, b::{c, d}}``) included, and inline paths (``crate::rng::stream(…)``) —
  resolved to the longest module prefix; ``super::x`` and ``self::x`` resolved from the
  module's place; a path that starts with a child module of the current one, in a ``use x::…``
  or inline (``pickle::f(…)`` in ``lib.rs``, whose children are the top-level modules;
  ``phases::step(…)`` in ``world/mod.rs``), as Rust resolves it. Any other first segment is no
  edge: an extern crate (``std::``, ``toml::``, ``shoal_core::``, ``::x::``), a type
  (``Vec::new``), or a module named only after a ``use`` (whose edge the ``use`` gives); a path
  is read whole (``std::path::Path`` names no module ``path``). Comments, strings and
  ``#[cfg(test)]`` items (``mod tests { … }``) are left out: edges from tests do not count.
  ``mod x;`` declarations are not edges. (Not read: names that only a glob ``use super::*``
  brings in, used bare.)
- ``envs/shoal`` and ``agents/shoal_agents`` (Python, by ``ast``): ``import pkg.x``,
  ``from pkg.x import …``, ``from pkg import x`` (x a submodule; otherwise the edge goes to the
  package's ``__init__``), relative imports, anywhere in the file (inside functions too); the
  values of a module-level ``_LAZY = {name: "submodule"}`` dict (PEP 562 lazy imports) count as
  imports of those submodules. ``__init__.py`` of the package is ``__init__``; a subpackage's
  is its name (``dataset``). Importing ``pkg.x`` does not count as importing ``pkg``'s
  ``__init__``, and modules outside the package (the compiled ``shoal._core``) are not nodes.

Floors: ``FLOORS`` below maps each package's modules to a floor number (``name::*`` / ``name.*``
covers a module's submodules). An edge may go to a lower floor or along a floor (if that does
not close a cycle), never to a higher one. ``--check`` fails on any cycle (a strongly connected
component of more than one module), any upward edge, and any module the map does not place.

Cross-package rules (``RULES``; ``--check`` fails on any violation, each names its file):

- ``envs/shoal`` never imports ``shoal_agents``: no ``import shoal_agents…``, ``from
  shoal_agents… import``, ``importlib.import_module("shoal_agents…")`` or ``__import__`` of it in
  any module, anywhere in the file (inside functions too).
- ``rust/core`` has no pyo3: ``rust/core/Cargo.toml`` has no ``pyo3``/``numpy`` (or
  ``pyo3-*``) dependency in any table — ``[dependencies]``, ``[dev-dependencies]``,
  ``[build-dependencies]``, ``[target.'…'.dependencies]``, a renamed one by its ``package`` —
  and no ``rust/core/src`` file has ``pyo3::``, ``numpy::`` or ``extern crate pyo3`` in its
  code (comments and strings do not count; its tests do).
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# ---------------------------------------------------------------- the floors (edit here)

FLOORS: dict[str, dict[str, int]] = {
    "rust/core": {
        # 1 ground
        "error": 1, "rng": 1, "kinematics": 1, "limits": 1, "state": 1,
        # 2 models
        "vehicle": 2, "actuation": 2, "grid": 2, "flow": 2, "disturbance": 2, "path": 2,
        "formation": 2, "sensors": 2, "acoustic": 2, "navigation": 2, "metrics": 2,
        # 3 controllers (the submodules may import control and each other, without a cycle)
        "control": 3, "control::*": 3,
        # 4 the scenario, 5 per-env mutable state
        "scenario": 4,
        "data": 5,
        # 6 the lane kernel (lanes, math, vehicle, flow, batch, dispatch, reference)
        "kernel": 6, "kernel::*": 6,
        # 7 the world (phases, snapshot), 8 the task, 9 the session
        "world": 7, "world::*": 7,
        "task": 8, "task::*": 8,
        "session": 9,
        # the crate root may import anything
        "lib": 10,
    },
    "rust/python": {
        # 1 conversions and errors, 2 the Scenario and World classes (world.rs builds from
        # scenario.rs; pickle.rs adds the World's pickling), 3 the module registration
        "error": 1, "convert": 1, "outputs": 1, "fields": 1,
        "scenario": 2, "world": 2, "pickle": 2,
        "lib": 3,
    },
    "envs/shoal": {
        # 1 leaves: no shoal imports of their own
        "kinematics": 1, "stats": 1, "currents": 1, "hooks": 1, "seeding": 1,
        # 2 the batched task over the core's World; the frozen benchmark tasks
        "formation": 2, "tasks": 2,
        # 3 what draws or records a task
        "render": 3, "episode": 3, "figures": 3, "viewer": 3, "ocean": 3,
        # 4 the environments
        "gym_env": 4, "formation_v1": 4, "sb3": 4,
        # 5 the package (registers the envs by entry-point strings), 6 the CLI
        "__init__": 5,
        "cli": 6, "__main__": 7,
    },
    "agents/shoal_agents": {
        # Being restructured concurrently (the dataset package, loading.py are new): edit freely.
        # 1 ground: versions, configs, the Ray cluster helper, the policy classes, the MLP, the
        # atomic writer of results files
        "version": 1, "config": 1, "cluster": 1, "policies": 1, "mlp": 1, "files": 1,
        # 2 evaluation; 3 the dataset's modules (along the floor, acyclic), 4 its package
        "evaluation": 2,
        "dataset.*": 3, "dataset": 4,
        # 5 learners, 6 the native PPO (it starts from a clone), 7 loading any saved policy
        # (dispatches to bc / native_ppo / rllib lazily)
        "bc": 5, "rllib": 5, "train": 5, "deploy": 5, "benchmarl": 5,
        "native_ppo": 6,
        "loading": 7,
        # 8 what runs many policies, 9 the CLI and the package facade, 10 python -m
        "leaderboard": 8, "sweep": 8, "bench": 8,
        "cli": 9, "__init__": 9,
        "__main__": 10,
    },
}  # fmt: skip

PACKAGES: dict[str, tuple[str, str]] = {  # name → (source directory, language)
    "rust/core": ("rust/core/src", "rust"),
    "rust/python": ("rust/python/src", "rust"),
    "envs/shoal": ("envs/shoal", "python"),
    "agents/shoal_agents": ("agents/shoal_agents", "python"),
}


@dataclass
class Graph:
    package: str
    modules: set[str]
    edges: dict[str, set[str]] = field(default_factory=dict)  # module → modules it imports

    def edge_list(self) -> list[tuple[str, str]]:
        return sorted((a, b) for a, bs in self.edges.items() for b in bs)


# ---------------------------------------------------------------- Rust

RUST_TOKEN = re.compile(
    r"""//[^\n]*                 # line comment (doc comments included)
      | /\*.*?\*/                # block comment (not nested)
      | \bb?r(\#*)".*?"\1        # raw string
      | b?"(?:\\.|[^"\\])*"      # string
      | b?'(?:\\.|[^'\\])'       # char (a lifetime 'a is left alone)
    """,
    re.DOTALL | re.VERBOSE,
)
CFG_TEST = re.compile(r"#\[cfg\(\s*test\s*\)\]")
USE = re.compile(r"\buse\s+([^;]*);")
# A path in code: ``crate::a::b``, ``super::x``, ``child::f`` (``::name::…``, an extern crate, is
# group 1 and skipped). It starts after no word character and no ``:``, so it is always a whole
# path: ``std::path::Path`` is one, not a ``path::Path`` inside it.
PATH = re.compile(r"(?<![\w:])(::\s*)?(\w+)((?:\s*::\s*\w+)+)")


def strip_rust(src: str) -> str:
    """The code without comments and string contents; their newlines stay, so a line of the
    result is the source's line."""

    def blank(m: re.Match[str]) -> str:
        text = m.group(0)
        return (" " if text.startswith("/") else '""') + "\n" * text.count("\n")

    return RUST_TOKEN.sub(blank, src)


def _skip_item(code: str, start: int) -> int:
    """The end of the item that starts at ``start``: after its first ``;`` at depth 0, or after
    the ``}`` that closes its first ``{`` (attributes ``#[…]`` in front of it are part of it)."""
    i, depth = start, 0
    while i < len(code):
        ch = code[i]
        if ch == "#" and code.startswith("#[", i) and depth == 0:
            j, d = i + 1, 0
            while j < len(code):  # skip the attribute's brackets
                d += {"[": 1, "]": -1}.get(code[j], 0)
                j += 1
                if d == 0:
                    break
            i = j
            continue
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
            if depth == 0:
                return i + 1
        elif ch == ";" and depth == 0:
            return i + 1
        i += 1
    return len(code)


def strip_cfg_test(code: str) -> str:
    """The code without its ``#[cfg(test)]`` items (a ``mod tests { … }`` block, a ``use``)."""
    out, pos = [], 0
    for m in CFG_TEST.finditer(code):
        if m.start() < pos:
            continue
        out.append(code[pos : m.start()])
        pos = _skip_item(code, m.end())
    out.append(code[pos:])
    return "".join(out)


def split_top(text: str) -> list[str]:
    """``a, b::{c, d}, e`` → ``["a", "b::{c, d}", "e"]``."""
    parts, depth, cur = [], 0, []
    for ch in text:
        if ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        depth += {"{": 1, "}": -1}.get(ch, 0)
        cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]


def expand_use(tree: str, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every path of a use tree: ``crate::{a, b::{c, self}}`` → (crate, a), (crate, b, c),
    (crate, b). ``as`` renames and ``*`` are dropped from the paths."""
    tree = re.sub(r"\s+", " ", tree).strip()
    if tree.startswith("::"):
        tree = tree[2:]
    brace = tree.find("{")
    if brace == -1:
        segs = [s.strip() for s in tree.split(" as ")[0].split("::") if s.strip()]
        segs = [s for s in segs if s != "*"]
        if segs and segs[-1] == "self":
            segs = segs[:-1]
        return [prefix + tuple(segs)]
    head = [s.strip() for s in tree[:brace].split("::") if s.strip()]
    inner = tree[brace + 1 : tree.rindex("}")]
    paths: list[tuple[str, ...]] = []
    for part in split_top(inner):
        paths += expand_use(part, prefix + tuple(head))
    return paths


def rust_module_name(src: Path, path: Path) -> str:
    rel = path.relative_to(src).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "mod":
        parts = parts[:-1]
    return "::".join(parts) if parts else "lib"


def resolve_rust(segs: tuple[str, ...], module: str, modules: set[str]) -> str | None:
    """The module a path names (its longest module prefix), from ``module``'s place."""
    here = [] if module == "lib" else module.split("::")
    if not segs:
        return None
    if segs[0] == "crate":
        base, rest = [], list(segs[1:])
    elif segs[0] in ("super", "self"):
        base, rest = list(here), list(segs)
        while rest and rest[0] in ("super", "self"):
            if rest.pop(0) == "super":
                base = base[:-1]
    else:  # a relative use: a child module of this one (or, in lib.rs, a top-level module)
        if "::".join([*here, segs[0]]) not in modules:
            return None
        base, rest = list(here), list(segs)
    best = "::".join(base) if base else "lib"
    for i in range(1, len(rest) + 1):
        candidate = "::".join(base + rest[:i])
        if candidate in modules:
            best = candidate
        else:
            break
    return best


def rust_edges_of(code: str, module: str, modules: set[str]) -> set[str]:
    targets: set[str] = set()
    for m in USE.finditer(code):
        for segs in expand_use(m.group(1)):
            t = resolve_rust(segs, module, modules)
            if t is not None:
                targets.add(t)
    rest = USE.sub(" ", code)
    for m in PATH.finditer(rest):
        if m.group(1):
            continue
        segs = (m.group(2), *[s for s in re.split(r"\s*::\s*", m.group(3)) if s])
        t = resolve_rust(segs, module, modules)
        if t is not None:
            targets.add(t)
    targets.discard(module)
    return targets


def source_graph(
    package: str,
    src: Path,
    suffix: str,
    name_of: Callable[[Path, Path], str],
    edges_of: Callable[[Path, str, set[str]], set[str]],
) -> Graph:
    """The graph of the ``suffix`` files under ``src``: ``name_of`` names a file's module,
    ``edges_of(path, module, modules)`` gives its imports."""
    files = {name_of(src, p): p for p in sorted(src.rglob(f"*{suffix}"))}
    g = Graph(package, set(files))
    for module, path in files.items():
        g.edges[module] = edges_of(path, module, g.modules)
    return g


def rust_graph(package: str, src: Path) -> Graph:
    def edges(path: Path, module: str, modules: set[str]) -> set[str]:
        return rust_edges_of(strip_cfg_test(strip_rust(path.read_text())), module, modules)

    return source_graph(package, src, ".rs", rust_module_name, edges)


# ---------------------------------------------------------------- Python


def py_module_name(src: Path, path: Path) -> str:
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1]
    return ".".join(parts)


def python_edges_of(tree: ast.AST, module: str, is_package: bool, pkg: str, modules: set[str]
                    ) -> set[str]:  # fmt: skip
    """Edges of one module; ``pkg`` is the package's import name (``shoal``)."""
    # The module's own package, as a list of names below pkg ("" = the package root).
    here = [] if module == "__init__" else module.split(".")
    package_parts = here if is_package else here[:-1]

    def name_of(parts: list[str]) -> str:
        return ".".join(parts) if parts else "__init__"

    def target(parts: list[str]) -> str | None:
        """The longest module prefix of a path below pkg (None outside the package's files:
        ``shoal._core``)."""
        if parts and name_of(parts[:1]) not in modules:
            return None
        best = None
        for i in range(len(parts), -1, -1):
            cand = name_of(parts[:i])
            if cand in modules:
                best = cand
                break
        return best

    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == pkg:
                    t = target(parts[1:])
                    if t is not None:
                        out.add(t)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package_parts[: len(package_parts) - (node.level - 1)]
                if node.level - 1 > len(package_parts):
                    continue
                parts = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == pkg:
                parts = node.module.split(".")[1:]
            else:
                continue
            for alias in node.names:
                sub = name_of([*parts, alias.name])
                if alias.name != "*" and sub in modules:
                    out.add(sub)
                else:
                    t = target(parts)
                    if t is not None:
                        out.add(t)
        elif (
            isinstance(node, ast.Assign)
            and any(isinstance(t, ast.Name) and t.id == "_LAZY" for t in node.targets)
            and isinstance(node.value, ast.Dict)
        ):
            for v in node.value.values:
                if isinstance(v, ast.Constant) and isinstance(v.value, str):
                    t = target([*package_parts, *v.value.split(".")])
                    if t is not None:
                        out.add(t)
    out.discard(module)
    return out


def python_graph(package: str, src: Path) -> Graph:
    def edges(path: Path, module: str, modules: set[str]) -> set[str]:
        tree = ast.parse(path.read_text(), str(path))
        return python_edges_of(tree, module, path.name == "__init__.py", src.name, modules)

    return source_graph(package, src, ".py", py_module_name, edges)


def build(package: str, root: Path = ROOT) -> Graph:
    directory, language = PACKAGES[package]
    src = root / directory
    return rust_graph(package, src) if language == "rust" else python_graph(package, src)


# ---------------------------------------------------------------- the cross-package rules

AGENTS = "shoal_agents"  # the agents' import name: envs/shoal never imports it
BINDING_CRATES = ("pyo3", "numpy")  # the binding's crates: rust/core never depends on them
DEPENDENCY_TABLES = ("dependencies", "dev-dependencies", "build-dependencies",
                     "dev_dependencies", "build_dependencies")  # fmt: skip
BINDING_PATH = re.compile(
    r"(?<![\w:])(?:::\s*)?(pyo3|numpy)\s*::|\bextern\s+crate\s+(pyo3|numpy)\b"
)


def imports_of(tree: ast.AST, pkg: str) -> list[tuple[int, str]]:
    """Every import of ``pkg`` or a module under it in a module, anywhere in the file (inside
    functions too), as (line, the statement): ``import pkg.x``, ``from pkg.x import y`` and
    ``importlib.import_module("pkg.x")`` / ``__import__("pkg")`` with a literal name."""
    found: list[tuple[int, str]] = []

    def under(name: str) -> bool:
        return name.split(".")[0] == pkg

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, f"import {a.name}") for a in node.names if under(a.name)]
        elif isinstance(node, ast.ImportFrom) and not node.level and under(node.module or ""):
            names = ", ".join(a.name for a in node.names)
            found.append((node.lineno, f"from {node.module} import {names}"))
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            arg = node.args[0]
            if (name in ("import_module", "__import__") and isinstance(arg, ast.Constant)
                    and isinstance(arg.value, str) and under(arg.value)):  # fmt: skip
                found.append((node.lineno, f"{name}({arg.value!r})"))
    return sorted(found)


def shoal_imports_no_agents(root: Path = ROOT) -> list[str]:
    """Rule: no module of envs/shoal imports shoal_agents (the environments come first: the
    agents are built on them, never the other way)."""
    src = root / PACKAGES["envs/shoal"][0]
    out = []
    for path in sorted(src.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        for line, what in imports_of(ast.parse(path.read_text(), str(path)), AGENTS):
            out.append(f"{rel}:{line}: imports {AGENTS} ({what})")
    return out


def core_has_no_pyo3(root: Path = ROOT) -> list[str]:
    """Rule: the core crate knows no Python: ``rust/core/Cargo.toml`` has no pyo3 or numpy
    dependency in any table (``[dependencies]``, ``[dev-dependencies]``,
    ``[build-dependencies]``, ``[target.'cfg(…)'.dependencies]``; renamed ones by their
    ``package``), and no ``rust/core/src`` file names ``pyo3::``/``numpy::`` in code (comments
    and strings do not count; its tests do) or declares ``extern crate pyo3``."""
    src = root / PACKAGES["rust/core"][0]
    manifest = src.parent / "Cargo.toml"
    rel_manifest = manifest.relative_to(root).as_posix()
    out = []
    data = tomllib.loads(manifest.read_text()) if manifest.exists() else {}
    tables = [(t, data.get(t)) for t in DEPENDENCY_TABLES]
    for target, spec in (data.get("target") or {}).items():
        tables += [(f"target.{target!r}.{t}", spec.get(t)) for t in DEPENDENCY_TABLES]
    for table, deps in tables:
        for key, dep in (deps or {}).items():
            crate = dep.get("package", key) if isinstance(dep, dict) else key
            if crate.replace("_", "-").split("-")[0] in BINDING_CRATES:
                named = key if crate == key else f"{key} (package {crate})"
                out.append(f"{rel_manifest}: [{table}] depends on {named}")
    for path in sorted(src.rglob("*.rs")):
        code = strip_rust(path.read_text())
        rel = path.relative_to(root).as_posix()
        for m in BINDING_PATH.finditer(code):
            line = code.count("\n", 0, m.start()) + 1
            what = f"extern crate {m.group(2)}" if m.group(2) else f"{m.group(1)}::"
            out.append(f"{rel}:{line}: references {what} (the core has no pyo3)")
    return out


# name → (the packages it is about, the check: its violations, each naming a file)
RULES: dict[str, tuple[tuple[str, ...], Callable[[Path], list[str]]]] = {
    "envs/shoal never imports shoal_agents": (("envs/shoal",), shoal_imports_no_agents),
    "rust/core has no pyo3": (("rust/core",), core_has_no_pyo3),
}


def rule_violations(packages: list[str] | None = None, root: Path = ROOT) -> dict[str, list[str]]:
    """Each rule about one of ``packages`` (all by default) → its violations."""
    return {name: check(root) for name, (about, check) in RULES.items()
            if packages is None or set(about) & set(packages)}  # fmt: skip


# ---------------------------------------------------------------- analysis


def cycles(g: Graph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.edges.get(v, ())):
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

    sys.setrecursionlimit(max(1000, 10 * len(g.modules)))
    for v in sorted(g.modules):
        if v not in index:
            visit(v)
    return sorted(out)


def floor_of(module: str, floors: dict[str, int]) -> int | None:
    if module in floors:
        return floors[module]
    parts = re.split(r"::|\.", module)
    for i in range(len(parts) - 1, 0, -1):
        for sep in ("::", "."):
            key = sep.join(parts[:i]) + sep + "*"
            if key in floors:
                return floors[key]
    return None


@dataclass
class Report:
    package: str
    graph: Graph
    cycles: list[list[str]]
    upward: list[tuple[str, int, str, int]]  # (from, its floor, to, its floor)
    unmapped: list[str]
    unused: list[str]  # floor-map entries that name no module (a note, not a failure)

    @property
    def ok(self) -> bool:
        return not (self.cycles or self.upward or self.unmapped)


def analyse(g: Graph, floors: dict[str, int]) -> Report:
    unmapped = sorted(m for m in g.modules if floor_of(m, floors) is None)
    upward = []
    for a, b in g.edge_list():
        fa, fb = floor_of(a, floors), floor_of(b, floors)
        if fa is not None and fb is not None and fb > fa:
            upward.append((a, fa, b, fb))
    unused = sorted(k for k in floors if not k.endswith("*") and k not in g.modules)
    return Report(g.package, g, cycles(g), upward, unmapped, unused)


def report(package: str, root: Path = ROOT, floors: dict[str, int] | None = None) -> Report:
    return analyse(build(package, root), FLOORS[package] if floors is None else floors)


# ---------------------------------------------------------------- output


def summary(r: Report, floors: dict[str, int]) -> str:
    g = r.graph
    lines = [f"== {r.package}: {len(g.modules)} modules, {len(g.edge_list())} edges "
             f"({'ok' if r.ok else 'FAILS'})"]  # fmt: skip
    by_floor: dict[int | None, list[str]] = {}
    for m in sorted(g.modules):
        by_floor.setdefault(floor_of(m, floors), []).append(m)
    for f in sorted(by_floor, key=lambda x: (x is None, x or 0)):
        label = "unmapped" if f is None else f"floor {f}"
        lines.append(f"  {label}: " + ", ".join(
            f"{m} → {{{', '.join(sorted(g.edges[m]))}}}" if g.edges[m] else m
            for m in by_floor[f]
        ))  # fmt: skip
    for c in r.cycles:
        lines.append(f"  cycle: {' ⇄ '.join(c)}")
        in_cycle = set(c)
        for a, b in g.edge_list():
            if a in in_cycle and b in in_cycle:
                lines.append(f"    edge in it: {a} → {b}")
    for a, fa, b, fb in r.upward:
        lines.append(f"  upward: {a} (floor {fa}) → {b} (floor {fb})")
    for m in r.unmapped:
        lines.append(f"  unmapped: {m} (add it to FLOORS[{r.package!r}])")
    for k in r.unused:
        lines.append(f"  note: the floor map's {k!r} names no module")
    return "\n".join(lines)


def mermaid(r: Report, floors: dict[str, int]) -> str:
    g = r.graph

    def node(m: str) -> str:
        return re.sub(r"\W", "_", m)

    lines = [f"%% {r.package}", "graph TD"]
    by_floor: dict[int | None, list[str]] = {}
    for m in sorted(g.modules):
        by_floor.setdefault(floor_of(m, floors), []).append(m)
    for f in sorted(by_floor, key=lambda x: (x is None, -(x or 0))):
        label = "unmapped" if f is None else f"floor {f}"
        sid = "unmapped" if f is None else f"floor{f}"
        lines.append(f'  subgraph {sid}["{label}"]')
        lines += [f'    {node(m)}["{m}"]' for m in by_floor[f]]
        lines.append("  end")
    bad = {(a, b) for a, _, b, _ in r.upward}
    for c in r.cycles:
        bad |= {(a, b) for a, b in g.edge_list() if a in c and b in c}
    for a, b in g.edge_list():
        arrow = "-.->|upward or cycle|" if (a, b) in bad else "-->"
        lines.append(f"  {node(a)} {arrow} {node(b)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="exit 1 on any failure")
    mode.add_argument("--mermaid", action="store_true", help="print Mermaid graphs")
    parser.add_argument("--package", choices=sorted(PACKAGES), action="append",
                        help="only this package (repeatable)")  # fmt: skip
    parser.add_argument("--root", type=Path, default=ROOT, help="the tree (default: this one)")
    args = parser.parse_args(argv)
    failed = False
    for package in args.package or list(PACKAGES):
        r = report(package, args.root)
        failed |= not r.ok
        if args.mermaid:
            print("```mermaid")
            print(mermaid(r, FLOORS[package]))
            print("```")
        else:
            print(summary(r, FLOORS[package]))
    if not args.mermaid:  # the Mermaid output is the graphs only (ARCHITECTURE.md's)
        rules = rule_violations(args.package, args.root)
        if rules:
            print("== rules")
        for name, violations in rules.items():
            failed |= bool(violations)
            print(f"  {name}: {'FAILS' if violations else 'ok'}")
            print("".join(f"    {v}\n" for v in violations), end="")
    return 1 if args.check and failed else 0


if __name__ == "__main__":
    sys.exit(main())
