"""Every package's module graph is acyclic and goes downhill only (``tests/layers.py``).

The floors are ``layers.FLOORS``; ``python tests/layers.py`` prints each graph and what fails,
``--mermaid`` draws them. The parser itself is tested on small inline samples below.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
import textwrap
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def _load():
    spec = importlib.util.spec_from_file_location("layers", HERE / "layers.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["layers"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


layers = _load()


@pytest.mark.parametrize("package", sorted(layers.PACKAGES))
def test_package_layers(package: str) -> None:
    r = layers.report(package)
    problems = [f"cycle: {' ⇄ '.join(c)}" for c in r.cycles]
    problems += [f"upward: {a} (floor {fa}) → {b} (floor {fb})" for a, fa, b, fb in r.upward]
    problems += [f"not in FLOORS[{package!r}]: {m}" for m in r.unmapped]
    assert not problems, f"{package}:\n  " + "\n  ".join(problems)


# ---------------------------------------------------------------- the parser on samples


def _rust_tree(tmp_path: Path, files: dict[str, str]) -> Path:
    src = tmp_path / "src"
    for name, text in files.items():
        path = src / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return src


def test_rust_edges_grouped_inline_super_and_tests_ignored(tmp_path: Path) -> None:
    src = _rust_tree(tmp_path, {
        "lib.rs": "pub mod rng;\npub mod state;\npub mod control;\npub mod world;\n"
                  "pub use world::World;\n",
        "rng.rs": "pub fn stream() {}\n",
        "state.rs": "// crate::world in a comment is no edge\nconst S: &str = \"crate::world\";\n",
        "control/mod.rs": "mod smc;\nuse self::smc::Smc;\n",
        "control/smc.rs": """
            use crate::{rng, state::{self, X}};
            use super::super::world as w;
            pub struct Smc;
            fn f() { let _ = crate::rng::stream(); }
            #[cfg(test)]
            mod tests {
                use crate::world::World;
                use super::*;
                #[test]
                fn t() { crate::world::helper(); }
            }
            """,
        "world/mod.rs": "mod snapshot;\nuse crate::control::Controller;\n",
        "world/snapshot.rs": "use super::World;\nuse crate::rng::stream;\n",
    })  # fmt: skip
    g = layers.rust_graph("sample", src)
    assert g.modules == {"lib", "rng", "state", "control", "control::smc", "world",
                         "world::snapshot"}  # fmt: skip
    assert g.edges["lib"] == {"world"}
    assert g.edges["state"] == set()
    assert g.edges["control"] == {"control::smc"}
    # world comes from `super::super::world`; nothing from the test module.
    assert g.edges["control::smc"] == {"rng", "state", "world"}
    assert g.edges["world::snapshot"] == {"world", "rng"}
    assert g.edges["world"] == {"control"}


def test_a_cycle_is_detected(tmp_path: Path) -> None:
    src = _rust_tree(tmp_path, {
        "lib.rs": "mod a;\nmod b;\nmod c;\n",
        "a.rs": "use crate::b::B;\n",
        "b.rs": "pub fn g() { crate::c::h() }\n",
        "c.rs": "use crate::{a::A};\n",
    })  # fmt: skip
    g = layers.rust_graph("sample", src)
    assert layers.cycles(g) == [["a", "b", "c"]]
    r = layers.analyse(g, {"lib": 9, "a": 1, "b": 1, "c": 1})
    assert not r.ok and not r.upward


def test_an_upward_edge_is_detected(tmp_path: Path) -> None:
    src = _rust_tree(tmp_path, {
        "lib.rs": "mod low;\nmod high;\n",
        "low.rs": "fn f() { let _ = crate::high::thing(); }\n",
        "high.rs": "use crate::low;\n",
    })  # fmt: skip
    g = layers.rust_graph("sample", src)
    r = layers.analyse(g, {"lib": 9, "low": 1, "high": 2})
    assert r.cycles == [["high", "low"]]
    assert r.upward == [("low", 1, "high", 2)]


def test_a_test_module_edge_is_ignored(tmp_path: Path) -> None:
    src = _rust_tree(tmp_path, {
        "lib.rs": "mod low;\nmod high;\n",
        "low.rs": """
            pub fn f() {}
            #[cfg(test)]
            mod tests {
                use crate::high::thing;
                fn t() { crate::high::other(); }
            }
            """,
        "high.rs": "use crate::low;\n",
    })  # fmt: skip
    g = layers.rust_graph("sample", src)
    r = layers.analyse(g, {"lib": 9, "low": 1, "high": 2})
    assert g.edges["low"] == set()
    assert r.ok


def test_unmapped_modules_fail_and_wildcards_place(tmp_path: Path) -> None:
    src = _rust_tree(tmp_path, {"lib.rs": "mod k;\n", "k/mod.rs": "mod x;\n", "k/x.rs": ""})
    g = layers.rust_graph("sample", src)
    assert layers.analyse(g, {"lib": 9, "k::*": 1, "k": 1}).ok
    r = layers.analyse(g, {"lib": 9, "k": 1})
    assert r.unmapped == ["k::x"] and not r.ok


def _py_edges(module: str, code: str, modules: set[str], is_package: bool = False) -> set[str]:
    tree = ast.parse(textwrap.dedent(code))
    return layers.python_edges_of(tree, module, is_package, "pkg", modules)


def test_python_imports() -> None:
    modules = {"__init__", "a", "b", "sub", "sub.c", "sub.d"}
    code = """
        import os
        import pkg.a
        from pkg import b, name_in_init
        from pkg._core import World
        from . import a
        from .sub import c
        def later():
            from pkg.sub.d import thing
    """
    assert _py_edges("a", code, modules) == {"b", "__init__", "sub.c", "sub.d"}
    # Inside a subpackage, relative imports resolve from it.
    assert _py_edges("sub.c", "from .d import x\nfrom .. import a\nfrom . import d\n",
                     modules) == {"sub.d", "a"}  # fmt: skip
    assert _py_edges("sub", "from .c import x\n", modules, is_package=True) == {"sub.c"}
    lazy = '_LAZY = {"f": "a", "g": "sub.d"}\n'
    assert _py_edges("__init__", lazy, modules, is_package=True) == {"a", "sub.d"}


def test_python_cycle_and_upward(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "low.py").write_text("def f():\n    from pkg.high import g\n")
    (pkg / "high.py").write_text("from . import low\n")
    (pkg / "sub" / "__init__.py").write_text("")
    g = layers.python_graph("sample", pkg)
    r = layers.analyse(g, {"__init__": 9, "low": 1, "high": 2, "sub": 3})
    assert r.cycles == [["high", "low"]]
    assert r.upward == [("low", 1, "high", 2)]


def test_mermaid_groups_floors() -> None:
    r = layers.report("envs/shoal")
    text = layers.mermaid(r, layers.FLOORS["envs/shoal"])
    assert text.splitlines()[1] == "graph TD"
    assert 'subgraph floor1["floor 1"]' in text
    assert "formation --> kinematics" in text
