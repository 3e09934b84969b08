"""Every package's module graph is acyclic and goes downhill only, and the cross-package rules
hold: envs/shoal never imports shoal_agents, rust/core has no pyo3 (``tests/layers.py``).

The floors are ``layers.FLOORS``; ``python tests/layers.py`` prints each graph and what fails,
``--mermaid`` draws them (ARCHITECTURE.md's graphs are that output). The parser and the rules
are tested on small samples below (inline, or written to a tmp_path tree).
"""

from __future__ import annotations

import ast
import difflib
import importlib.util
import re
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


def test_cross_package_rules_hold() -> None:
    assert layers.rule_violations() == {name: [] for name in layers.RULES}


def test_check_passes_on_the_tree(capsys: pytest.CaptureFixture[str]) -> None:
    assert layers.main(["--check"]) == 0
    out = capsys.readouterr().out
    assert "envs/shoal never imports shoal_agents: ok" in out
    assert "rust/core has no pyo3: ok" in out


MERMAID = re.compile(r"^```mermaid\n%% (\S+)\n.*?^```$", re.MULTILINE | re.DOTALL)


def test_architecture_md_draws_the_current_graphs(capsys: pytest.CaptureFixture[str]) -> None:
    """ARCHITECTURE.md's Mermaid graphs are ``python tests/layers.py --mermaid``'s, package by
    package (paste that output over them when an edge or a floor changes)."""
    drawn = {m.group(1): m.group(0) for m in MERMAID.finditer((HERE.parent / "ARCHITECTURE.md")
                                                              .read_text())}  # fmt: skip
    assert layers.main(["--mermaid"]) == 0
    current = {m.group(1): m.group(0) for m in MERMAID.finditer(capsys.readouterr().out)}
    assert sorted(current) == sorted(layers.PACKAGES)
    assert sorted(drawn) == sorted(current), "ARCHITECTURE.md lacks or adds a package's graph"
    stale = {p: "".join(difflib.unified_diff(drawn[p].splitlines(True),
                                             current[p].splitlines(True), f"ARCHITECTURE.md {p}",
                                             f"--mermaid {p}", n=0))
             for p in current if drawn[p] != current[p]}  # fmt: skip
    assert not stale, "ARCHITECTURE.md's graphs are stale:\n" + "\n".join(stale.values())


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


def test_rust_inline_paths_from_child_modules(tmp_path: Path) -> None:
    """A bare ``child::f(…)`` is an edge when ``child`` is a child module of the file's (in
    lib.rs: a top-level module), resolved to the longest module prefix; an extern crate, std, a
    type, a module that is no child, a comment, a string or a test module gives none."""
    src = _rust_tree(tmp_path, {
        "lib.rs": """
            mod control;
            mod fields;
            mod path;
            mod pickle;
            mod world;
            use pyo3::prelude::*;
            fn register(m: &Module) -> PyResult<()> {
                fields::register(m)?;
                m.add_function(wrap_pyfunction!(pickle::_world_from_state, m)?)?;
                let _ = pickle :: load::<World>(&[]);
                let _ = control::smc::Smc::new();
                let toml = toml::from_str("path::x")?; // extern crate; a string
                let p = std::path::Path::new(""); // std's path, not the module
                let w = ::world::x(); // an extern crate named world
                let v = Vec::<u8>::new();
                let s = shoal_core::world::World::new();
                // path::in_a_comment();
                Ok(())
            }
            #[cfg(test)]
            mod tests {
                fn t() { path::helper(); }
            }
            """,
        "control/mod.rs": "pub mod smc;\n",
        "control/smc.rs": "pub struct Smc;\n",
        "fields.rs": "pub fn register() {}\n",
        "path.rs": "",
        # Not children of pickle: in Rust these need a `use`, which would give the edge.
        "pickle.rs": "fn f() { fields::register(); let _ = world::x(); }\n",
        "world/mod.rs": "mod snapshot;\nfn f() { snapshot::take(); path::x(); smc::y(); }\n",
        "world/snapshot.rs": "use crate::path;\nfn g() { path::z(); }\n",
    })  # fmt: skip
    g = layers.rust_graph("sample", src)
    assert g.edges["lib"] == {"fields", "pickle", "control::smc"}  # smc: the longest prefix
    assert g.edges["pickle"] == set()
    assert g.edges["world"] == {"world::snapshot"}
    assert g.edges["world::snapshot"] == {"path"}  # from the `use`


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


# ---------------------------------------------------------------- the cross-package rules


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root


def test_shoal_importing_shoal_agents_fails(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                            ) -> None:  # fmt: skip
    clean = {
        "envs/shoal/__init__.py": "import shoal_agents_extra\nfrom shoal import tasks\n",
        "envs/shoal/tasks.py": '"""import shoal_agents in a docstring"""\n# import shoal_agents\n',
    }
    bad = {
        **clean,
        "envs/shoal/gym_env.py": """
            import numpy as np

            def load(path):
                from shoal_agents.loading import load_policy, ActFn
                return load_policy(path)
            """,
        "envs/shoal/cli.py": """
            import importlib
            import shoal_agents.bc as bc
            cli = importlib.import_module("shoal_agents.cli")
            """,
    }
    root = _write(tmp_path / "bad", bad)
    assert layers.shoal_imports_no_agents(root) == [
        "envs/shoal/cli.py:3: imports shoal_agents (import shoal_agents.bc)",
        "envs/shoal/cli.py:4: imports shoal_agents (import_module('shoal_agents.cli'))",
        "envs/shoal/gym_env.py:5: imports shoal_agents (from shoal_agents.loading import "
        "load_policy, ActFn)",
    ]
    assert layers.main(["--check", "--root", str(root), "--package", "envs/shoal"]) == 1
    out = capsys.readouterr().out
    assert "envs/shoal never imports shoal_agents: FAILS" in out
    assert "envs/shoal/gym_env.py:5: imports shoal_agents" in out
    # The same tree without the imports passes: the failure was the rule's.
    root = _write(tmp_path / "clean", clean)
    assert layers.shoal_imports_no_agents(root) == []
    assert layers.main(["--check", "--root", str(root), "--package", "envs/shoal"]) == 0


def test_pyo3_in_the_core_fails(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    manifest = """
        [package]
        name = "shoal-core"

        [dependencies]
        serde.workspace = true
        {dependency}

        [dev-dependencies]
        approx = "0.5"
        {dev_dependency}

        [target.'cfg(unix)'.dependencies]
        libc = "0.2"
        {target_dependency}
        """
    lib = """
        //! The binding (pyo3::prelude, numpy::PyArray1) lives in rust/python.
        pub mod world;
        pub const NOTE: &str = "numpy::x is a string";
        """
    world = """
        /* a block comment
           over two lines */
        use pyo3::prelude::*;
        pub fn f() -> ::numpy::PyArray1<f64> { todo!() }
        pub mod mynumpy {}
        #[cfg(test)]
        mod tests { extern crate numpy; }
        """
    bad = textwrap.dedent(manifest).format(
        dependency='py = { package = "pyo3", version = "0.30" }',
        dev_dependency="numpy.workspace = true",
        target_dependency='pyo3-build-config = "0.30"',
    )
    root = _write(tmp_path / "bad", {"rust/core/Cargo.toml": bad, "rust/core/src/lib.rs": lib,
                                     "rust/core/src/world.rs": world})  # fmt: skip
    assert layers.core_has_no_pyo3(root) == [
        "rust/core/Cargo.toml: [dependencies] depends on py (package pyo3)",
        "rust/core/Cargo.toml: [dev-dependencies] depends on numpy",
        "rust/core/Cargo.toml: [target.'cfg(unix)'.dependencies] depends on pyo3-build-config",
        "rust/core/src/world.rs:4: references pyo3:: (the core has no pyo3)",
        "rust/core/src/world.rs:5: references numpy:: (the core has no pyo3)",
        "rust/core/src/world.rs:8: references extern crate numpy (the core has no pyo3)",
    ]
    assert layers.main(["--check", "--root", str(root), "--package", "rust/core"]) == 1
    out = capsys.readouterr().out
    assert "rust/core has no pyo3: FAILS" in out and "rust/core/Cargo.toml: [dev-dep" in out
    # The same tree without them passes: the failure was the rule's.
    clean = textwrap.dedent(manifest).format(dependency="", dev_dependency="",
                                             target_dependency="")  # fmt: skip
    root = _write(tmp_path / "clean", {"rust/core/Cargo.toml": clean, "rust/core/src/lib.rs": lib,
                                       "rust/core/src/world.rs": "pub fn f() {}\n"})  # fmt: skip
    assert layers.core_has_no_pyo3(root) == []
    assert layers.main(["--check", "--root", str(root), "--package", "rust/core"]) == 0
