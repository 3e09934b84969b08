"""Case generators of the fuzzer: scenario TOML mutations, hostile binding calls, tampered
pickles. Every case is data: a list of Python statements (see ``worker.py``) plus the variables
they use (``TOML``), so a case is its own reproducer.

Scenario cases also keep the mutation operations that made their TOML (``meta.ops``) and the
seed they started from, so the minimizer can drop operations one by one.
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import tomlemit
from shoal._core import CONTROLLER_KINDS

NAN = float("nan")
INF = float("inf")

INTERESTING = [
    0,
    0.0,
    -0.0,
    1,
    -1,
    -1.0,
    0.5,
    2,
    1e300,
    -1e300,
    1e-300,
    -1e-300,
    5e-324,
    NAN,
    INF,
    -INF,
    2**31,
    2**32,
    2**62,
    2**63 - 1,
    -(2**63),
    2**64,
    10**6,
    10**9,
    1e9,
    1e6,
    1.7976931348623157e308,
    3,
    # The core's limits (rust/core/src/limits.rs) and either side of them.
    1e6,
    -1e6,
    1000001.0,
    999999.0,
    1e-5,
    9.9e-6,
    1e-3,
    9.9e-4,
    50.0,
    50.1,
    20.0,
    20.1,
    10000,
    10001,
    2**20,
    2**20 + 1,
    64,
    65,
    256,
    257,
    1000,
    1001,
    100000,
    100001,
    4096,
    4097,
    1e10,
]
VALUE_LABELS = {id(v): repr(v) for v in INTERESTING}
KINDS = list(CONTROLLER_KINDS)  # the core's names (ControllerKind)
ENUM_STRINGS = [
    "helix",
    "lawnmower",
    "waypoints",
    "samples",
    "none",
    "uniform",
    "meandering_jet",
    "gauss_markov",
    "wrench",
    "thrusters",
    "force",
    "guidance",
    "triangle",
    "line",
    "v",
    "diamond",
    "column",
    "custom",
    "leader_path",
    "leader_state",
    "path",
    "now",
    *KINDS,
    "lauv",
    "lauv_paper",
    "remus100",
    "paper",
    "still_water",
]
ODD_STRINGS = ["", "x", "ü", "x" * 5000, "nonexistent.toml", "/dev/null", "../paper.toml", "\t"]
SCENARIO_WEIGHTS = {"expanded": 0.5, "raw": 0.2, "corpus": 0.3}


def scenario_names() -> list[str]:
    import shoal

    return list(shoal.scenario_presets())


# ----------------------------------------------------------------------------------------------
# Document paths and operations.


def walk(node: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple[Any, ...], Any]]:
    """Every (path, value) below ``node``."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*path, k), v
            yield from walk(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*path, i), v
            yield from walk(v, (*path, i))


def _copy(x: Any) -> Any:
    """A deep copy of plain data (dicts, lists, scalars), much faster than copy.deepcopy."""
    if isinstance(x, dict):
        return {k: _copy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_copy(v) for v in x]
    return x


def _get(doc: Any, path: list[Any]) -> Any:
    node = doc
    for p in path:
        in_dict = isinstance(node, dict) and isinstance(p, str) and p in node
        in_list = isinstance(node, list) and isinstance(p, int) and 0 <= p < len(node)
        if in_dict or in_list:
            node = node[p]
        else:
            raise KeyError(p)
    return node


def _parent(doc: Any, path: list[Any], create: bool) -> Any:
    node = doc
    for p in path[:-1]:
        if isinstance(node, dict) and isinstance(p, str):
            if p not in node or not isinstance(node[p], dict | list):
                if not create:
                    raise KeyError(p)
                node[p] = {}
            node = node[p]
        elif isinstance(node, list) and isinstance(p, int) and 0 <= p < len(node):
            node = node[p]
        else:
            raise KeyError(p)
    return node


def _generated(gen: str, n: int, args: dict[str, Any]) -> dict[str, Any]:
    """Deterministic long arrays (kept as a short operation, not as data)."""
    x0, y0, z0 = args.get("start", [40.0, 40.0, 5.0])
    dt = args.get("dt", 1.0)
    step = args.get("step", 0.05)
    if gen == "samples":
        times = [i * dt for i in range(n)]
        points = [[x0 + i * step, y0, z0] for i in range(n)]
        return {"times": times, "points": points}
    if gen == "samples_unsorted":
        times = [float((i * 7919) % max(n, 1)) for i in range(n)]
        points = [[x0 + (i % 5) * step, y0, z0] for i in range(n)]
        return {"times": times, "points": points}
    if gen == "waypoints":
        mode = args.get("mode", "line")
        if mode == "same":
            pts = [[x0, y0, z0]] * n
        elif mode == "zigzag":
            pts = [[x0 + (i % 2) * step, y0 + i * step, z0] for i in range(n)]
        else:
            pts = [[x0 + i * step, y0, z0] for i in range(n)]
        return {"points": pts}
    if gen == "offsets":
        return {"offsets": [[-4.0 * (i + 1), 4.0 * ((-1) ** i), 0.0] for i in range(n)]}
    if gen == "divisors":
        return {"layer_divisors": [1.0 + i * args.get("inc", 1.0) for i in range(n)]}
    if gen == "vehicles":
        return {}
    raise ValueError(gen)


def apply_ops(doc: dict[str, Any], ops: list[dict[str, Any]]) -> dict[str, Any]:
    """Apply mutation operations leniently (an operation whose path is gone is skipped)."""
    doc = _copy(doc)
    for op in ops:
        try:
            _apply(doc, op)
        except (KeyError, IndexError, TypeError, ValueError):
            continue
    return doc


def _apply(doc: dict[str, Any], op: dict[str, Any]) -> None:
    kind, path = op["op"], list(op["path"])
    if kind == "set":
        parent = _parent(doc, path, create=True)
        key = path[-1]
        if isinstance(parent, list):
            parent[key] = _copy(op["value"])
        else:
            parent[key] = _copy(op["value"])
    elif kind == "del":
        parent = _parent(doc, path, create=False)
        del parent[path[-1]]
    elif kind == "extend":
        node = _get(doc, path)
        if not isinstance(node, list):
            raise TypeError
        node.extend(_copy(node) * (op["times"] - 1))
    elif kind == "truncate":
        node = _get(doc, path)
        if not isinstance(node, list):
            raise TypeError
        del node[op["len"] :]
    elif kind == "gen":
        node = _get(doc, path) if path else doc
        if not isinstance(node, dict):
            raise TypeError
        node.update(_generated(op["gen"], op["n"], op.get("args", {})))
    elif kind == "vehicles":
        # n copies of a vehicle, renamed and spread over the workspace.
        vs = doc["vehicles"]
        proto = vs[op.get("src", 0) % len(vs)]
        lo, hi = _workspace(doc)
        out = list(vs)
        for i in range(op["n"]):
            v = _copy(proto)
            v["name"] = f"fz{i}"
            f = (i * 0.618034) % 1.0
            v["position"] = [
                lo[0] + (hi[0] - lo[0]) * f,
                lo[1] + (hi[1] - lo[1]) * (1 - f),
                (lo[2] + hi[2]) / 2,
            ]
            out.append(v)
        doc["vehicles"] = out
    else:
        raise ValueError(kind)


def _workspace(doc: dict[str, Any]) -> tuple[list[float], list[float]]:
    ws = doc.get("workspace", {}) if isinstance(doc.get("workspace"), dict) else {}
    lo, hi = ws.get("min", [0.0, 0.0, 0.0]), ws.get("max", [80.0, 80.0, 20.0])
    try:
        lo = [float(x) for x in lo][:3]
        hi = [float(x) for x in hi][:3]
        if len(lo) == 3 and len(hi) == 3 and all(math.isfinite(x) for x in lo + hi):
            return lo, hi
    except (TypeError, ValueError):
        pass
    return [0.0, 0.0, 0.0], [80.0, 80.0, 20.0]


def path_label(path: list[Any]) -> str:
    return ".".join("#" if isinstance(p, int) else str(p) for p in path)


def value_label(v: Any) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, dict):
        return "{" + str(v.get("kind", v.get("mode", "table"))) + "}"
    if isinstance(v, list):
        return f"list{len(v)}"
    if isinstance(v, str):
        return "str" if len(v) > 20 else repr(v)
    if isinstance(v, int) and abs(v) > 10**6:
        return f"2**{abs(v).bit_length() - 1}" if v > 0 else f"-2**{abs(v).bit_length() - 1}"
    return repr(v)


def op_tag(op: dict[str, Any]) -> str:
    label = path_label(op["path"])
    if op["op"] == "set":
        return f"set:{label}={value_label(op['value'])}"
    if op["op"] == "gen":
        return f"gen:{label}:{op['gen']}:{op['n']}"
    if op["op"] in ("extend", "truncate"):
        return f"{op['op']}:{label}:{op.get('times', op.get('len'))}"
    if op["op"] == "vehicles":
        return f"vehicles:{op['n']}"
    return f"{op['op']}:{label}"


# ----------------------------------------------------------------------------------------------


class Seed:
    """A scenario document to mutate, and where it came from."""

    def __init__(self, name: str, doc: dict[str, Any], origin: str, preset: str | None) -> None:
        self.name, self.doc, self.origin, self.preset = name, doc, origin, preset


class Generator:
    """Makes cases from a seeded RNG, the shoal presets and the kept corpus."""

    def __init__(self, seed: int, corpus: Path | list[Path] | None) -> None:
        import shoal

        self.rng = random.Random(seed)
        self.seed = seed
        self.count = 0
        self.presets = list(shoal.scenario_presets())
        self.seeds: dict[str, list[Seed]] = {"expanded": [], "raw": [], "corpus": []}
        self.vehicle_params: list[dict[str, Any]] = []
        self.strings = list(ENUM_STRINGS)
        for name in self.presets:
            w = shoal.World(name)
            doc = tomllib.loads(w.scenario_toml)
            self.seeds["expanded"].append(Seed(f"expanded:{name}", doc, "expanded", name))
            raw = tomllib.loads(shoal.preset_toml(name))
            self.seeds["raw"].append(Seed(f"raw:{name}", raw, "raw", name))
            for v in doc.get("vehicles", []):
                if isinstance(v.get("params"), dict):
                    self.vehicle_params.append(v["params"])
        for name in shoal.vehicle_presets():
            self.vehicle_params.append(tomllib.loads(shoal.preset_toml(name)))
        self.corpus_cases: list[dict[str, Any]] = []
        folders = [] if corpus is None else [corpus] if isinstance(corpus, Path) else corpus
        for folder in folders:
            if folder.is_dir():
                for f in sorted(folder.iterdir()):
                    self._load_corpus_file(f)
        self.pickle_shapes: dict[str, dict[str, Any]] = {}

    def _load_corpus_file(self, f: Path) -> None:
        try:
            if f.suffix == ".toml":
                doc = tomllib.loads(f.read_text(encoding="utf-8"))
                self.seeds["corpus"].append(Seed(f"corpus:{f.name}", doc, "corpus", None))
            elif f.suffix == ".json":
                case = json.loads(f.read_text(encoding="utf-8"))
                if isinstance(case, dict) and "code" in case:
                    self.corpus_cases.append(case)
        except (OSError, ValueError, tomllib.TOMLDecodeError):
            pass

    def add_corpus(self, case: dict[str, Any]) -> None:
        """Use a newly kept case as a seed from now on."""
        if case["target"] == "scenario":
            try:
                doc = tomllib.loads(case["vars"]["TOML"])
            except (tomllib.TOMLDecodeError, KeyError):
                return
            self.seeds["corpus"].append(Seed(f"corpus:{case['id']}", doc, "corpus", None))

    def _id(self, target: str) -> str:
        self.count += 1
        return f"{target[0]}{self.seed}-{self.count}"

    # -- numbers --------------------------------------------------------------------------------

    def number(self, v: Any = None) -> Any:
        r = self.rng
        if isinstance(v, int | float) and not isinstance(v, bool) and r.random() < 0.55:
            choice = r.randrange(7)
            if choice == 0 and math.isfinite(float(v)):
                return float(v) * 10 ** r.uniform(-8, 8)
            if choice in (5, 6) and math.isfinite(float(v)):
                # A moderate change keeps the scenario valid more often (and stepping).
                x = float(v) * 10 ** r.uniform(-1.5, 1.5) * r.choice([1, 1, 1, -1])
                return int(x) if isinstance(v, int) else x
            if choice == 1:
                return -v
            if choice == 2:
                return float(v) if isinstance(v, int) else int(v) if math.isfinite(v) else 0
            if choice == 3 and math.isfinite(float(v)):
                return float(v) * (1 + r.choice([1e-12, -1e-12, 1e-6]))
            return float(v) * r.choice([2, 10, 1000, 0.5])
        return r.choice(INTERESTING)

    def odd_value(self, v: Any) -> Any:
        r = self.rng
        opts: list[Any] = ["x", True, [], {}, 1, 1.5, [[0.0]], {"kind": "none"}]
        if not isinstance(v, list):
            opts.append([v, v])
        if isinstance(v, int | float) and not isinstance(v, bool):
            opts.append(str(v))
        return r.choice(opts)

    # -- scenario cases ------------------------------------------------------------------------

    def pick_seed(self) -> Seed:
        r = self.rng
        groups = [g for g in SCENARIO_WEIGHTS if self.seeds[g]]
        weights = [SCENARIO_WEIGHTS[g] for g in groups]
        group = r.choices(groups, weights)[0]
        return r.choice(self.seeds[group])

    def scenario_case(self) -> dict[str, Any]:
        r = self.rng
        seed = self.pick_seed()
        ops: list[dict[str, Any]] = []
        doc = seed.doc
        gentle = r.random() < 0.3
        if gentle:
            # Moderate changes of a few numbers: mostly valid scenarios with unusual dynamics,
            # flown longer (where a NaN would surface).
            paths = [
                p for p, v in walk(doc) if isinstance(v, int | float) and not isinstance(v, bool)
            ]
            for _ in range(r.choice([1, 2, 3, 5, 8])):
                if not paths:
                    break
                p = list(r.choice(paths))
                v = _get(doc, p)
                x = float(v) * 10 ** r.uniform(-1.0, 1.0) * (1 if r.random() < 0.85 else -1)
                ops.append({"op": "set", "path": p, "value": int(x) if isinstance(v, int) else x})
            doc = apply_ops(doc, ops)
        else:
            for _ in range(min(1 + int(r.expovariate(0.9)), 6)):
                new = self.mutation(doc, seed)
                ops.extend(new)
                doc = apply_ops(doc, new)
        run = self.run_params(doc)
        if gentle:
            run["steps"] = r.choice([5, 20, 50])
            run["num_envs"] = min(run["num_envs"], 3)
            run["actions"] = r.choice(["random", "zero", "extreme"])
        return self.scenario_from_ops(seed, ops, run)

    def run_params(self, doc: dict[str, Any]) -> dict[str, Any]:
        r = self.rng
        via = r.choices(
            ["world", "task", "gym", "vector", "pickle", "kernel", "replay", "batch"],
            [60, 12, 5, 3, 8, 6, 2, 4],
        )[0]
        controllers: Any = None
        if r.random() < 0.12:
            controllers = r.choice(
                [
                    "adaptive_smc_mpc",
                    "pid",
                    "traditional_smc",
                    {"follower_1": "adaptive_smc_mpc"},
                    {1: "adaptive_smc_mpc"},
                    {"leader": "adaptive_smc_mpc"},
                ]
            )
        return {
            "num_envs": r.choices([1, 2, 3, 33], [60, 20, 15, 5])[0],
            "seed": r.choice([0, 1, 7, 2**63, 2**64 - 1, r.randrange(2**32)]),
            "steps": r.choices([1, 2, 3, 5, 12], [30, 25, 20, 15, 10])[0],
            "actions": r.choices(["zero", "random", "extreme", "float32"], [40, 35, 15, 10])[0],
            "via": via,
            "controllers": controllers,
            "kernel": r.choice([("scalar", 0.0), ("reference", 1e-6), ("avx2", 0.0)]),
        }

    def scenario_from_ops(
        self, seed: Seed, ops: list[dict[str, Any]], run: dict[str, Any], overlay: bool = False
    ) -> dict[str, Any]:
        doc = apply_ops(seed.doc, ops)
        if overlay and seed.preset is not None:
            doc = overlay_doc(seed, doc, ops)
        try:
            text = tomlemit.dumps(doc)
        except (TypeError, ValueError, RecursionError):
            text = tomlemit.dumps(seed.doc)
        case = {
            "target": "scenario",
            "id": self._id("scenario"),
            "vars": {"TOML": text},
            "code": scenario_code(run),
            "tags": [op_tag(op) for op in ops],
            "meta": {"seed": seed.name, "ops": ops, "run": run, "overlay": overlay},
        }
        return case

    def mutation(self, doc: dict[str, Any], seed: Seed) -> list[dict[str, Any]]:
        r = self.rng
        kinds: list[tuple[Callable[[dict[str, Any]], list[dict[str, Any]]], float]] = [
            (self.m_number, 0.33),
            (self.m_delete, 0.08),
            (self.m_type, 0.06),
            (self.m_extend, 0.06),
            (self.m_truncate, 0.06),
            (self.m_swap, 0.07),
            (self.m_template, 0.28),
            (self.m_string, 0.06),
        ]
        fns, weights = zip(*kinds, strict=True)
        for _ in range(10):
            ops = r.choices(fns, weights)[0](doc)
            if ops:
                return ops
        return []

    def _leaves(self, doc: dict[str, Any], pred: Callable[[Any], bool]) -> list[tuple[Any, ...]]:
        return [p for p, v in walk(doc) if pred(v)]

    def m_number(self, doc: dict[str, Any]) -> list[dict[str, Any]]:
        paths = self._leaves(doc, lambda v: isinstance(v, int | float) and not isinstance(v, bool))
        if not paths:
            return []
        p = list(self.rng.choice(paths))
        return [{"op": "set", "path": p, "value": self.number(_get(doc, p))}]

    def m_delete(self, doc: dict[str, Any]) -> list[dict[str, Any]]:
        paths = [p for p, _ in walk(doc) if isinstance(p[-1], str)]
        if not paths:
            return []
        return [{"op": "del", "path": list(self.rng.choice(paths))}]

    def m_type(self, doc: dict[str, Any]) -> list[dict[str, Any]]:
        paths = [p for p, _ in walk(doc)]
        if not paths:
            return []
        p = list(self.rng.choice(paths))
        return [{"op": "set", "path": p, "value": self.odd_value(_get(doc, p))}]

    def m_extend(self, doc: dict[str, Any]) -> list[dict[str, Any]]:
        paths = self._leaves(doc, lambda v: isinstance(v, list) and 0 < len(v) <= 50)
        if self.rng.random() < 0.3 and isinstance(doc.get("vehicles"), list) and doc["vehicles"]:
            n = self.rng.choice([1, 2, 5, 20, 60])
            return [{"op": "vehicles", "path": [], "n": n, "src": self.rng.randrange(3)}]
        if not paths:
            return []
        times = self.rng.choice([2, 3, 10, 100, 1000])
        return [{"op": "extend", "path": list(self.rng.choice(paths)), "times": times}]

    def m_truncate(self, doc: dict[str, Any]) -> list[dict[str, Any]]:
        paths = self._leaves(doc, lambda v: isinstance(v, list) and len(v) > 0)
        if not paths:
            return []
        p = list(self.rng.choice(paths))
        n = len(_get(doc, p))
        return [{"op": "truncate", "path": p, "len": self.rng.randrange(n)}]

    def m_swap(self, doc: dict[str, Any]) -> list[dict[str, Any]]:
        r = self.rng
        if r.random() < 0.35 and isinstance(doc.get("vehicles"), list) and doc["vehicles"]:
            i = r.randrange(len(doc["vehicles"]))
            params = r.choice(self.vehicle_params)
            return [
                {"op": "del", "path": ["vehicles", i, "model"]},
                {"op": "set", "path": ["vehicles", i, "params"], "value": params},
            ]
        other = r.choice(self.seeds["expanded"] + self.seeds["raw"]).doc
        keys = [k for k in other if k != "name"]
        if not keys:
            return []
        k = r.choice(keys)
        return [{"op": "set", "path": [k], "value": other[k]}]

    def m_string(self, doc: dict[str, Any]) -> list[dict[str, Any]]:
        paths = self._leaves(doc, lambda v: isinstance(v, str))
        if not paths:
            return []
        p = list(self.rng.choice(paths))
        v = self.rng.choice(self.strings if self.rng.random() < 0.7 else ODD_STRINGS)
        return [{"op": "set", "path": p, "value": v}]

    # Templates: grammar-aware sections that reach the parts a blind mutation rarely does.

    def m_template(self, doc: dict[str, Any]) -> list[dict[str, Any]]:
        r = self.rng
        lo, hi = _workspace(doc)
        start = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2]
        with contextlib.suppress(KeyError, IndexError, TypeError, ValueError):
            pos = [float(x) for x in doc["vehicles"][0]["position"]][:3]
            start = pos if len(pos) == 3 else start
        n_veh = len(doc.get("vehicles", []) or []) if isinstance(doc.get("vehicles"), list) else 0
        pick = r.choice
        num = self.number

        def maybe(v: Any) -> Any:
            return num(v) if r.random() < 0.4 else v

        t = r.randrange(17)
        if t == 0:
            n = pick([0, 1, 2, 3, 4, 50, 1000, 20000])
            dt = pick([1.0, 0.1, 1e-9, 0.0, -1.0, NAN, 1e300, 1.0, 1.0])
            gen = pick(["samples", "samples", "samples_unsorted"])
            return [
                {"op": "set", "path": ["path"], "value": {"kind": "samples"}},
                {
                    "op": "gen",
                    "path": ["path"],
                    "gen": gen,
                    "n": n,
                    "args": {"dt": dt, "start": start, "step": pick([0.05, 0.0, 1e-12, 100.0])},
                },
            ]
        if t == 1:
            value = {
                "kind": "lawnmower",
                "origin": [maybe(start[0]), maybe(start[1])],
                "heading": maybe(0.0),
                "lane_length": maybe(20.0),
                "lane_spacing": maybe(5.0),
                "lanes": pick([0, 1, 2, 4, 10**6, 2**62, 2**63 - 1, 3]),
                "depth": maybe(start[2]),
                "speed": maybe(1.0),
            }
            return [{"op": "set", "path": ["path"], "value": value}]
        if t == 2:
            n = pick([0, 1, 2, 3, 4, 100, 5000])
            mode = pick(["line", "same", "zigzag"])
            return [
                {
                    "op": "set",
                    "path": ["path"],
                    "value": {"kind": "waypoints", "speed": maybe(1.0)},
                },
                {
                    "op": "gen",
                    "path": ["path"],
                    "gen": "waypoints",
                    "n": n,
                    "args": {"start": start, "mode": mode, "step": pick([5.0, 0.0, 1e-9, 1e6])},
                },
            ]
        if t == 3:
            value = {
                "kind": "helix",
                "center": [maybe(40.0), maybe(40.0)],
                "radius": maybe(20.0),
                "start_depth": maybe(4.0),
                "depth_rate": maybe(0.08),
                "speed": maybe(1.0),
                "start_angle": maybe(-1.5707963267948966),
                "clockwise": pick([True, False]),
            }
            return [{"op": "set", "path": ["path"], "value": value}]
        if t == 4:
            value = {"kind": "uniform", "velocity": [maybe(0.1), maybe(0.0), maybe(0.0)]}
            if r.random() < 0.6:
                value["change_time"] = maybe(30.0)
                value["velocity_after"] = [maybe(0.0), maybe(0.45), 0.0]
            if r.random() < 0.3:
                value["layer_divisors"] = [maybe(1.0), maybe(2.0)]
            return [{"op": "set", "path": ["flow"], "value": value}]
        if t == 5:
            value = {
                "kind": "gauss_markov",
                "mean": [maybe(0.1), maybe(0.0), 0.0],
                "std": [maybe(0.05), maybe(0.05), maybe(0.0)],
                "time_constant": maybe(30.0),
                "max_speed": maybe(1.0),
            }
            return [{"op": "set", "path": ["flow"], "value": value}]
        if t == 6:
            ops: list[dict[str, Any]] = [
                {"op": "set", "path": ["flow", "kind"], "value": "meandering_jet"},
                {
                    "op": "set",
                    "path": ["flow", "raster_cell"],
                    "value": pick([0.0, 1e-3, 1e-6, 1e-300, 0.25, 1.0, 1e300, NAN, -1.0]),
                },
            ]
            if r.random() < 0.3:
                ops.append(
                    {
                        "op": "gen",
                        "path": ["flow"],
                        "gen": "divisors",
                        "n": pick([0, 1, 2, 100, 20000]),
                        "args": {"inc": pick([1.0, 0.0, -1.0])},
                    }
                )
            return ops
        if t == 7:
            shape = pick(["triangle", "line", "v", "diamond", "column", "custom", "wedge"])
            value = {"shape": shape, "spacing": maybe(4.0)}
            if r.random() < 0.5:
                value["anchor"] = pick(["leader_path", "leader_state"])
                value["comm_delay"] = pick([0.0, 0.1, 0.05, 1.0, 59.9, 60.0, 61.0, 1e300, NAN])
                value["comm_position_noise"] = maybe(0.1)
                value["comm_velocity_noise"] = maybe(0.05)
            ops = [{"op": "set", "path": ["formation"], "value": value}]
            if shape == "custom" or r.random() < 0.2:
                n = pick([0, 1, max(n_veh - 1, 0), n_veh, 100, 10000])
                ops.append({"op": "gen", "path": ["formation"], "gen": "offsets", "n": n})
            return ops
        if t == 8:
            value = {
                k: maybe(0.05)
                for k in (
                    "position_noise",
                    "attitude_noise",
                    "velocity_noise",
                    "angular_rate_noise",
                )
            }
            return [{"op": "set", "path": ["sensors"], "value": value}]
        if t == 9:
            value: dict[str, Any] = {}
            for key, base in (
                ("flow_speed", [0.5, 1.5]),
                ("disturbance", [0.5, 1.5]),
                ("model_error", [0.0, 0.3]),
            ):
                if r.random() < 0.6:
                    lo_, hi_ = base
                    if r.random() < 0.5:
                        lo_, hi_ = maybe(lo_), maybe(hi_)
                    if r.random() < 0.1:
                        lo_, hi_ = hi_, lo_
                    value[key] = [lo_, hi_]
            for key in ("start_offset", "path_shift"):
                if r.random() < 0.5:
                    value[key] = maybe(1.0)
            return [{"op": "set", "path": ["randomize"], "value": value}]
        if t == 10:
            mpc = {
                "horizon": pick([0, 1, 6, 50, 1000, 10**6, 2**32, 2**63 - 1]),
                "max_iterations": pick([0, 1, 50, 10**5, 2**32 - 1, 2**32]),
            }
            for key in (
                "tracking_weight",
                "smoothness_weight",
                "reference_weight",
                "decay_time",
                "observer_gain",
                "forecast_gain_error",
                "forecast_time_error",
            ):
                if r.random() < 0.25:
                    mpc[key] = num(1.0)
            if r.random() < 0.3:
                mpc["forecast"] = pick(["path", "now", "none", "future"])
            ops = [{"op": "set", "path": ["controller", "mpc"], "value": mpc}]
            for i in range(n_veh):
                if r.random() < 0.7:
                    ops.append(
                        {
                            "op": "set",
                            "path": ["vehicles", i, "controller"],
                            "value": "adaptive_smc_mpc",
                        }
                    )
            return ops
        if t == 11:
            ops = []
            for i in range(n_veh):
                if r.random() < 0.6:
                    ops.append(
                        {
                            "op": "set",
                            "path": ["vehicles", i, "controller"],
                            "value": pick([*KINDS, "bogus"]),
                        }
                    )
            return ops
        if t == 12:
            value = {
                "bound": [maybe(20.0), maybe(20.0), maybe(0.0)],
                "components": pick([0, 1, 3, 100, 10**4, 10**7, 10**9, 2**62]),
                "frequency_range": [maybe(0.01), maybe(0.1)],
            }
            return [{"op": "set", "path": ["disturbance"], "value": value}]
        if t == 13:
            if r.random() < 0.5:
                value = {
                    "mode": "wrench",
                    "wrench_limit": [maybe(60.0), 60.0, 60.0, maybe(5.0), 20.0, 20.0],
                }
                return [{"op": "set", "path": ["actuation"], "value": value}]
            keys = [
                "k1",
                "k2",
                "k3",
                "l1",
                "l2",
                "t1",
                "t2",
                "t3",
                "t4",
                "r1",
                "r2",
                "r3",
                "max_thrust",
                "time_constant",
            ]
            value = {"mode": "thrusters", "allocation": pick(["force", "guidance"])}
            base = {
                "k1": 0.5,
                "k2": 0.5,
                "k3": 1.0,
                "l1": 0.9,
                "l2": 0.9,
                "t1": 1.0,
                "t2": 1.0,
                "t3": 0.3,
                "t4": 0.3,
                "r1": -0.05,
                "r2": -0.05,
                "r3": 0.5,
                "max_thrust": 50.0,
                "time_constant": 0.05,
            }
            for k in keys:
                value[k] = maybe(base[k]) if r.random() < 0.3 else base[k]
            return [{"op": "set", "path": ["actuation"], "value": value}]
        if t == 14:
            if not n_veh:
                return []
            i = r.randrange(n_veh)
            sub = pick(["crossflow_drag", "hull_lift", "fins", "linear_damping_fade", "density"])
            path = ["vehicles", i, "params", sub]
            if sub == "crossflow_drag":
                value: Any = {
                    "cd": maybe(1.0),
                    "draft": maybe(0.15),
                    "strips": pick([0, 1, 20, 1000, 1001, 10**9, 2**64 - 1]),
                }
            elif sub == "hull_lift":
                value = {
                    "area": maybe(0.02),
                    "span": maybe(0.15),
                    "cd0": maybe(0.1),
                    "oswald": maybe(0.9),
                }
            elif sub == "fins":
                value = [
                    {
                        "position": [maybe(-0.4), 0.0, 0.0],
                        "normal": [0.0, maybe(1.0), 0.0],
                        "lift_constant": maybe(9.8),
                    }
                ] * pick([1, 4, 100])
            else:
                value = num(1.0)
            return [{"op": "set", "path": path, "value": value}]
        if t == 15:
            pairs = [
                (1e-9, 0.1),
                (1e-6, 0.1),
                (0.1, 0.1),
                (1e-300, 1e-300),
                (1e-5, 1.0),
                (0.01, 1e300),
                (0.01, 0.1),
                (1e-4, 10.0),
                (5e-324, 5e-324),
            ]
            p_dt, c_dt = pick(pairs)
            ops = [
                {"op": "set", "path": ["time", "physics_dt"], "value": p_dt},
                {"op": "set", "path": ["time", "control_dt"], "value": c_dt},
            ]
            if r.random() < 0.3:
                ops.append({"op": "set", "path": ["time", "duration"], "value": num(60.0)})
            return ops
        ws = pick(
            [
                ([0.0, 0.0, 0.0], [80.0, 80.0, 20.0]),
                ([-1e300, -1e300, 0.0], [1e300, 1e300, 1e300]),
                ([-1e6, -1e6, 0.0], [1e6, 1e6, 1e4]),
                ([0.0, 0.0, -20.0], [80.0, 80.0, 0.0]),
                ([39.0, 15.0, 3.0], [41.0, 25.0, 5.0]),
            ]
        )
        value = {"min": ws[0], "max": ws[1], "free_surface": pick([True, False])}
        return [{"op": "set", "path": ["workspace"], "value": value}]

    # -- binding cases -------------------------------------------------------------------------

    def binding_case(self) -> dict[str, Any]:
        r = self.rng
        if self.corpus_cases and r.random() < 0.1:
            base = r.choice([c for c in self.corpus_cases if c["target"] == "binding"] or [None])
            if base is not None:
                case = _copy(base)
                case["id"] = self._id("binding")
                extra = self.hostile_stmt(r.random() < 0.5)
                case["code"].insert(max(len(case["code"]) - 3, 0), extra)
                case["tags"] = [*case.get("tags", []), extra["tag"]]
                return case
        scen = r.choice(self.presets)
        n = r.choice([1, 1, 2, 3])
        ctor = f"w = shoal.World({scen!r}, {n}"
        if r.random() < 0.15:
            ctor += f", threads={r.choice([1, 2])}"
        if r.random() < 0.1:
            ctor += ", controllers='adaptive_smc_mpc'"
        code: list[dict[str, Any]] = [
            {"src": ctor + ")", "kind": "setup"},
            {"src": "E, V, A = w.num_envs, w.num_vehicles, w.action_dim", "kind": "setup"},
        ]
        is_reset = r.random() < 0.85
        if is_reset:
            code.append({"src": f"w.reset(seed={r.randrange(100)})", "kind": "setup"})
            if r.random() < 0.5:
                code.append({"src": "w.step(np.zeros((E, V, A)))", "kind": "setup"})
        task = r.random() < 0.3 and scen != "still_water"
        if task:
            code.append({"src": "w.configure_task([1], max_episode_steps=5)", "kind": "setup"})
            code.append({"src": "L = 1", "kind": "setup"})
            if is_reset:
                code.append({"src": "w.task_reset(seed=0)", "kind": "setup"})
        tags = []
        for _ in range(r.choice([1, 1, 2, 3, 4])):
            st = self.hostile_stmt(task)
            tags.append(st["tag"])
            code.append(st)
        # The probe: after the hostile calls a normal reset and step must still work.
        code.append({"src": "w.reset(seed=0)", "kind": "check"})
        code.append({"src": "w.step(np.zeros((E, V, A)))", "kind": "check"})
        code.append({"src": "w.step(np.full((E, V, A), 1e3))", "kind": "check"})
        if task:
            code.append({"src": "w.task_step(np.zeros((E, L, A)))", "kind": "check"})
        return {
            "target": "binding",
            "id": self._id("binding"),
            "vars": {},
            "code": code,
            "tags": tags,
            "meta": {},
        }

    def arr(self, shape: str = "(E, V, A)", allow_nan: bool = True) -> tuple[str, str]:
        """A hostile array expression for an argument of that shape; and its label."""
        r = self.rng
        s = shape
        opts = [
            (f"np.zeros({s})", "zeros"),
            (f"np.ones({s}) * 1e300", "1e300"),
            (f"np.full({s}, 5e-324)", "denormal"),
            (f"np.full({s}, -1e300)", "-1e300"),
            (f"np.zeros({s}, dtype=np.float32)", "f32"),
            (f"np.full({s}, 3e38, dtype=np.float32)", "f32max"),
            (f"np.zeros({s}, dtype=np.int64)", "int64"),
            (f"np.zeros({s}, dtype=bool)", "bool"),
            (f"np.zeros({s}, dtype=np.complex128)", "complex"),
            (f"np.zeros({s}, dtype=np.float16)", "f16"),
            (f"np.ones({s}, dtype='>f8')", "bigendian"),
            (f"np.ones({s}, dtype='>f4')", "bigendian32"),
            (f"np.zeros({s}, dtype=object)", "object"),
            (f"np.asfortranarray(np.random.default_rng(0).uniform(-1, 1, {s}))", "fortran"),
            (f"np.random.default_rng(1).uniform(-1e3, 1e3, {s})[::-1]", "negstride"),
            (f"np.broadcast_to(np.float64(0.5), {s})", "zerostride"),
            (f"ro(np.zeros({s}))", "readonly"),
            (f"np.ma.masked_array(np.zeros({s}), mask=True)", "masked"),
            (f"unaligned({s})", "unaligned"),
            (f"np.zeros({s}).view(Sub)", "subclass"),
            (f"np.zeros({s}).tolist()", "list"),
            (f"np.zeros({s})[None]", "extradim"),
            (f"np.zeros({s})[..., :0]", "empty"),
            ("np.zeros(())", "0d"),
            ("np.float64(0.0)", "scalar"),
            ("None", "None"),
            ("'abc'", "str"),
            (f"memoryview(np.zeros({s}))", "memoryview"),
            (f"np.lib.stride_tricks.as_strided(np.zeros(1), {s}, (0,) * len({s}))", "strided0"),
        ]
        if allow_nan:
            opts += [
                (f"np.full({s}, np.nan)", "nan"),
                (f"np.full({s}, np.inf)", "inf"),
                (f"np.full({s}, -np.inf)", "-inf"),
                (f"np.full({s}, np.nan, dtype=np.float32)", "f32nan"),
                (f"np.full({s}, np.float32(3.4e38)) * np.float32(10)", "f32inf"),
            ]
        if s.startswith("(E"):
            rest = s[2:]
            opts += [
                (f"np.zeros((E + 1{rest})", "wrongshape"),
                (f"np.zeros((0{rest})", "zeroenvs"),
                (f"np.zeros({s})[..., 0]", "missingdim"),
                (
                    "np.zeros((E, V, 2 * A))[:, :, ::2]" if "V" in s else f"np.zeros({s})",
                    "noncontig",
                ),
            ]
        return r.choice(opts)

    def int_value(self) -> str:
        return self.rng.choice(
            [
                "0",
                "1",
                "-1",
                "2",
                "True",
                "False",
                "1.5",
                "None",
                "'0'",
                "2**31",
                "2**32",
                "2**62",
                "2**63 - 1",
                "2**63",
                "2**64 - 1",
                "2**64",
                "2**200",
                "-2**63",
                "10**9",
                "np.int64(1)",
                "np.uint64(2**64 - 1)",
                "np.int8(-1)",
                "float('nan')",
                "[0]",
                "np.array(1)",
                "np.array([1])",
            ]
        )

    def seed_value(self, count: str = "E") -> str:
        r = self.rng
        return r.choice(
            [
                "0",
                "None",
                "2**64 - 1",
                "2**64",
                "-1",
                "2**200",
                "True",
                "1.5",
                "'3'",
                "float('nan')",
                "np.uint64(2**64 - 1)",
                "np.int64(-1)",
                f"list(range({count}))",
                f"[2**64 - 1] * {count}",
                f"[0] * ({count} + 1)",
                f"[None] * {count}",
                "[]",
                f"np.arange({count}, dtype=np.uint64)",
                f"np.full({count}, -1)",
                f"(i for i in range({count}))",
                f"range({count})",
                "{0: 1}",
                f"[True] * {count}",
                f"[2**63] * {count}",
                f"[1.5] * {count}",
                f"['1'] * {count}",
            ]
        )

    def float_value(self) -> str:
        return self.rng.choice(
            [
                "0.0",
                "-0.0",
                "1.0",
                "-1.0",
                "float('nan')",
                "float('inf')",
                "-float('inf')",
                "1e300",
                "-1e300",
                "5e-324",
                "1e-300",
                "2**64",
                "True",
                "None",
                "'1'",
                "[1.0]",
                "np.float32('nan')",
                "np.float64(1e308) * 10",
            ]
        )

    def vec(self, n: int) -> tuple[str, str]:
        r = self.rng
        opts = [
            (f"[0.0] * {n}", "zeros"),
            (f"[float('nan')] * {n}", "nan"),
            (f"[float('inf')] * {n}", "inf"),
            (f"[1e300] * {n}", "1e300"),
            (f"[-1e300] * {n}", "-1e300"),
            (f"[0.0] * {n - 1}", "short"),
            (f"[0.0] * {n + 1}", "long"),
            (f"np.zeros({n})", "ndarray"),
            (f"np.zeros({n}, dtype=np.float32)", "f32"),
            (f"['0'] * {n}", "strs"),
            ("None", "None"),
            (f"[[0.0]] * {n}", "nested"),
            (f"{{{', '.join(f'{i}: 0.0' for i in range(n))}}}", "dict"),
            (f"tuple([0.0] * {n})", "tuple"),
            (f"[1e30] * {n}", "1e30"),
        ]
        if n == 3:
            opts += [
                ("[0.0, 1.5707963267948966, 0.0]", "pitch90"),
                ("[0.0, -1.5690509975429023, 0.0]", "pitch-89.9"),
                ("[1e6, 1e6, 1e6]", "bigangle"),
                ("[40.0, 40.0, -1.0]", "abovesurface"),
                ("[40.0, 40.0, 1e4]", "deep"),
                ("[-1e9, 1e9, 5.0]", "outside"),
            ]
        return r.choice(opts)

    def hostile_stmt(self, task: bool) -> dict[str, Any]:
        """One hostile call on ``w`` (or on a fresh world); tag = method + argument label."""
        r = self.rng
        which = r.randrange(27)
        iv, fv, sv = self.int_value, self.float_value, self.seed_value
        if which == 0:
            scen = r.choice(
                [
                    *map(repr, self.presets),
                    "''",
                    "'nonexistent'",
                    "'/dev/null'",
                    "'/'",
                    "'scenarios/paper.toml'",
                    "5",
                    "None",
                    "'paper\\x00'",
                    "'scenarios/vehicles/lauv.toml'",
                ]
            )
            n = r.choice(
                [
                    "1",
                    "0",
                    "-1",
                    "1.5",
                    "True",
                    "'2'",
                    "None",
                    "2**31",
                    "10**6",
                    "10**9",
                    "2**62",
                    "2**64",
                    "2**200",
                    "np.int64(2)",
                    "100000",
                    "2**20",
                    "2**20 + 1",
                    "2**18",
                    "2**18 + 1",
                    "87381",
                    "87382",
                    "349525",
                    "349526",
                ]
            )
            th = r.choice(
                [
                    "None",
                    "0",
                    "1",
                    "-1",
                    "10**6",
                    "2**64",
                    "True",
                    "2.0",
                    "'1'",
                    "64",
                    "2**32",
                    "256",
                    "257",
                ]
            )
            ctl = r.choice(
                [
                    "None",
                    "'pid'",
                    "'bogus'",
                    "{}",
                    "{'leader': 'pid'}",
                    "{0: 'external'}",
                    "{99: 'pid'}",
                    "{-1: 'pid'}",
                    "{True: 'pid'}",
                    "{'nope': 'pid'}",
                    "{'leader': 5}",
                    "['pid']",
                    "5",
                    "{2**70: 'pid'}",
                    "{1.5: 'pid'}",
                    "{None: 'pid'}",
                ]
            )
            src = f"wh = shoal.World({scen}, {n}, threads={th}, controllers={ctl})"
            if n in ("1", "True", "np.int64(2)", "1.5", "'2'"):
                src += "; wh.reset(seed=0); wh.step(np.zeros((wh.num_envs, wh.num_vehicles, "
                src += "wh.action_dim)))"
            tag = f"World:{scen}:{n}:{th}:{ctl}"
            if r.random() < 0.3:
                # Memory pressure: only this much more address space (MiB) for the call, so an
                # allocation that fails must become MemoryError, never an abort.
                extra = r.choice([20, 100, 300, 600])
                src = f"with tight({extra}):\n    {src.replace('; ', chr(10) + '    ')}"
                tag += f":tight{extra}"
            return {"src": src, "kind": "hostile", "tag": tag}
        if which == 1:
            text = r.choice(
                [
                    "''",
                    "'x'",
                    "'[[['",
                    "'base = \"paper\"'",
                    "'base = \"paper\"\\n[time]\\nphysics_dt = 0'",
                    "'a = 1\\n' * 10**5",
                    "'\\x00'",
                    "'\"' * 10**6",
                    "5",
                    "b'name = 1'",
                    '\'[[vehicles]]\\nname = "a"\\nmodel = "lauv"\\nposition = [1.0, 1.0, 1.0]\'',
                    "'base = \"paper\"\\nbase2 = 1'",
                    "'[' * 10**5",
                    "'a = ' + '[' * 10**5",
                    "'a = ' + '{b = ' * 10**4",
                    "'base = \"base = 1\"'",
                    "'x = 1\\n' + 'y = \"' + 'z' * 10**7 + '\"'",
                ]
            )
            n = r.choice(["1", "2", "0", "10**9", "-1"])
            return {
                "src": f"wh = shoal.World.from_toml({text}, {n})",
                "kind": "hostile",
                "tag": f"from_toml:{text[:30]}:{n}",
            }
        if which == 2:
            s = sv()
            return {"src": f"w.reset(seed={s})", "kind": "hostile", "tag": f"reset:{s}"}
        if which == 3:
            idx = r.choice(
                [
                    "[0]",
                    "[-1]",
                    "[E]",
                    "[10**9]",
                    "[2**64]",
                    "[0, 0, 0]",
                    "[]",
                    "[True]",
                    "None",
                    "'0'",
                    "np.array([0])",
                    "[0.5]",
                    "list(range(E))",
                    "[2**63]",
                ]
            )
            seeds = r.choice(
                ["None", "[0]", "[-1]", "[2**64]", "[]", "[0, 1]", "'0'", "[0] * 3", "[None]"]
            )
            return {
                "src": f"w.reset_envs({idx}, {seeds})",
                "kind": "hostile",
                "tag": f"reset_envs:{idx}:{seeds}",
            }
        if which in (4, 5, 6):
            a, label = self.arr("(E, V, A)")
            kind = "hostile"
            return {"src": f"w.step({a})", "kind": kind, "tag": f"step:{label}"}
        if which == 7:
            if not task:
                learned = r.choice(
                    [
                        "[1]",
                        "[0]",
                        "[5]",
                        "[1, 1]",
                        "[]",
                        "[-1]",
                        "[2**64]",
                        "[1, 2]",
                        "'1'",
                        "[True]",
                        "[1.0]",
                        "list(range(V))",
                    ]
                )
            else:
                learned = "[1]"
            kw = []
            if r.random() < 0.7:
                kw.append(f"max_episode_steps={iv()}")
            else:
                kw.append("max_episode_steps=5")
            for key in ("residual_scale", "observation_noise"):
                if r.random() < 0.4:
                    kw.append(f"{key}={fv()}")
            if r.random() < 0.4:
                kw.append(f"leader_delay={r.choice(['0', '1', '10**9', '2**62', '-1', '10**6'])}")
            if r.random() < 0.3:
                kw.append(
                    "weights="
                    + r.choice(
                        [
                            "(nan, 0, 0, 0)".replace("nan", "float('nan')"),
                            "(1.0, 1.0)",
                            "(1e300,) * 4",
                            "None",
                            "'a'",
                            "(float('inf'), 0.0, 0.0, 0.0)",
                        ]
                    )
                )
            if r.random() < 0.2:
                kw.append(f"expert={r.choice(['0', '1', 'None', '2', 'False'])}")
            src = f"w.configure_task({learned}, {', '.join(kw)})"
            out = {"src": src, "kind": "hostile", "tag": f"configure_task:{learned}:{kw}"}
            return out
        if which == 8:
            s = sv()
            envs = r.choice(
                ["None", "[0]", "[-1]", "[10**9]", "[0, 0]", "[]", "list(range(E))", "[E]", "'0'"]
            )
            return {
                "src": f"w.task_reset(seed={s}, envs={envs})",
                "kind": "hostile",
                "tag": f"task_reset:{s}:{envs}",
            }
        if which in (9, 10):
            shape = r.choice(["(E, L, A)", "(E, L, A)", "(E, V, A)", "(E, 1, A)"])
            a, label = self.arr(shape)
            return {
                "src": f"w.task_step({a})",
                "kind": "hostile",
                "needs": ["L"] if "L" in shape else [],
                "tag": f"task_step:{shape}:{label}",
            }
        if which == 11:
            return {"src": "w.task_observe()", "kind": "hostile", "tag": "task_observe"}
        if which in (12, 13):
            env = r.choice(["0", "0", "E - 1", "E", "-1", "10**9", "2**64", "True", "None"])
            veh = r.choice(["0", "1", "V - 1", "V", "-1", "2**64"])
            p, lp = self.vec(3)
            a_, la = self.vec(3)
            v_, lv = self.vec(6)
            if r.random() < 0.5:
                p, lp = "[40.0, 40.0, 5.0]", "ok"
            if r.random() < 0.4:
                a_, la = "[0.0, 0.0, 0.0]", "ok"
            if r.random() < 0.4:
                v_, lv = "[0.0] * 6", "ok"
            src = f"w.set_vehicle_state({env}, {veh}, {p}, {a_}, {v_})"
            return {"src": src, "kind": "hostile", "tag": f"set_vehicle_state:{lp}:{la}:{lv}"}
        if which == 14:
            n = r.choice(["1", "3", "0", "10**6"])
            x = r.choice(
                [
                    "np.full(N, 40.0)",
                    "np.full(N, np.nan)",
                    "np.full(N, 1e300)",
                    "np.full(N, -1e300)",
                    "np.full(N, 1e18)",
                    "np.full(N, -1.0)",
                    "np.full(N, 5e-324)",
                    "np.zeros(N, dtype=np.float32)",
                    "np.zeros((N, 2))",
                    "np.zeros(N + 1)",
                    "np.full(N, 40.0)[::-1]",
                    "[40.0] * N",
                    "np.full(N, 9.2e18)",
                ]
            )
            t = r.choice(
                [
                    "np.zeros(N)",
                    "np.full(N, 1e300)",
                    "np.full(N, -1e300)",
                    "np.full(N, np.inf)",
                    "np.full(N, 1e18)",
                    "np.full(N, -5.0)",
                ]
            )
            env = r.choice(["0", "0", "E", "-1", "10**9"])
            src = (
                f"(lambda N: w.flow_velocity({x}, np.full(N, 40.0), np.full(N, 5.0), {t}, "
                f"env={env}))({n})"
            )
            kind = "hostile_nan" if "nan" in x or "inf" in t else "hostile"
            return {"src": src, "kind": kind, "tag": f"flow_velocity:{x}:{t}:{env}"}
        if which == 15:
            t = r.choice(
                [
                    "np.zeros(3)",
                    "np.array([np.nan])",
                    "np.array([np.inf])",
                    "np.array([1e300])",
                    "np.array([-1e300])",
                    "np.array([1e18])",
                    "np.zeros(0)",
                    "np.zeros((2, 2))",
                    "np.zeros(3, dtype=np.float32)",
                    "np.zeros(10**6)",
                    "np.array([-1.0])",
                    "[0.0]",
                ]
            )
            env = r.choice(["0", "E", "-1", "2**64"])
            veh = r.choice(["0", "V - 1", "V", "-1"])
            kind = "hostile_nan" if "nan" in t or "inf" in t else "hostile"
            return {
                "src": f"w.disturbance_force({env}, {veh}, {t})",
                "kind": kind,
                "tag": f"disturbance_force:{t}:{env}:{veh}",
            }
        if which == 16:
            env = r.choice(["0", "E - 1", "E", "-1", "10**9", "2**64", "True", "None", "'0'"])
            return {"src": f"w.metrics({env})", "kind": "hostile", "tag": f"metrics:{env}"}
        if which == 17:
            # The learned followers' observations through the task (the one supported path),
            # on a world of its own: hostile learned lists, a hostile collision distance (the
            # scenario's [metrics]), observed after the world's reset, before or after the
            # task's.
            learned = r.choice(["[1]", "[0]", "[]", "[V]", "[-1]", "[1, 1, 1]", "[2**64]"])
            # Most hostile distances are refused at the scenario: often a valid one, so that
            # the learned list reaches the task.
            cd = fv() if r.random() < 0.4 else r.choice(["0.0", "1.0", "1e6", "1e-300", "50.0"])
            scen = r.choice(self.presets)
            reset = r.random() < 0.5
            calls = f"t.reset(seed=0), t.configure_task({learned}, max_episode_steps=5), "
            calls += "t.task_reset(seed=0), " if reset else ""
            sc = f"shoal.Scenario({scen!r}).derive({{'metrics': {{'collision_distance': {cd}}}}})"
            return {
                "src": f"(lambda t: ({calls}t.task_observe())[-1])(shoal.World({sc}, 1))",
                "kind": "hostile",
                "tag": f"task_learners:{learned}:{cd}:{'reset' if reset else 'fresh'}",
            }
        if which == 18:
            veh = r.choice(
                [
                    "0",
                    "1",
                    "'leader'",
                    "'follower_1'",
                    "V",
                    "-1",
                    "2**64",
                    "None",
                    "1.0",
                    "'nope'",
                    "True",
                ]
            )
            kind = r.choice([*map(repr, KINDS), "'bogus'", "''", "None", "5", "'ADAPTIVE_SMC'"])
            return {
                "src": f"w.set_controller({veh}, {kind})",
                "kind": "hostile",
                "tag": f"set_controller:{veh}:{kind}",
            }
        if which == 19:
            k = r.choice(
                [
                    "'auto'",
                    "'avx512'",
                    "'avx2'",
                    "'scalar'",
                    "'reference'",
                    "''",
                    "'AVX2'",
                    "None",
                    "5",
                ]
            )
            return {"src": f"setattr(w, 'kernel', {k})", "kind": "hostile", "tag": f"kernel:{k}"}
        if which == 20:
            return {
                "src": "w = pickle.loads(pickle.dumps(w))",
                "kind": "hostile",
                "tag": "pickle_roundtrip",
            }
        if which == 21:
            props = (
                "controllers",
                "num_envs",
                "num_vehicles",
                "action_dim",
                "actuation_mode",
                "action_limit",
                "physics_dt",
                "control_dt",
                "substeps",
                "duration",
                "threads",
                "kernel",
                "scenario_name",
                "scenario_toml",
                "vehicle_names",
                "workspace",
                "seeds",
            )
            m = r.choice(["diag(w)", "w.state()", "w.__repr__()"])
            src = f"([getattr(w, p) for p in {props!r}], {m})"
            return {"src": src, "kind": "hostile", "tag": f"getters:{m}"}
        if which == 22:
            args = r.choice(
                [
                    "[40.0], [40.0], [5.0], [0.0]",
                    "np.full((2, 2), 40.0), 40.0, 5.0, 0.0",
                    "[np.nan], 1, 1, 1",
                    "1e300, 1e300, 1e300, 1e300",
                    "[], [], [], []",
                    "np.zeros((3,)), np.zeros((4,)), 0, 0",
                    "'a', 0, 0, 0",
                    "np.zeros((10**3, 10**3)), 0.0, 0.0, 0.0",
                ]
            )
            scen = r.choice(["w", "'paper'", "'nope'", "5", "'current_step'"])
            extra = r.choice(
                ["", ", seed=None", ", seed=-1", ", seed=[1, 2]", ", env=E", ", env=-1"]
            )
            kind = "hostile_nan" if "nan" in args else "hostile"
            src = f"shoal.flow_velocity({args}, scenario={scen}{extra})"
            return {"src": src, "kind": kind, "tag": f"shoal.flow_velocity:{args[:20]}:{scen}"}
        if which == 23:
            return self.env_stmt()
        if which in (25, 26):
            return self.pressure_stmt()
        name = r.choice(["'paper'", "'lauv'", "''", "None", "5", "'x' * 10**6", "'paper\\x00'"])
        return {"src": f"shoal.preset_toml({name})", "kind": "hostile", "tag": f"preset:{name}"}

    def pressure_stmt(self) -> dict[str, Any]:
        """A call made with little address space left (``tight``): running out of memory must
        raise MemoryError, never abort the process."""
        r = self.rng
        extra = r.choice([10, 50, 100, 200, 400, 800])
        call, label = r.choice(
            [
                ("wh = shoal.World('paper', 87381)", "World:max"),
                ("wh = shoal.World('still_water', 2**18)", "World:max1"),
                ("wh = shoal.World('paper', 20000)", "World:20000"),
                ("wh = shoal.World('paper_wrench', 5000, threads=8)", "World:threads"),
                ("w.reset(seed=0)", "reset"),
                ("w.step(np.zeros((E, V, A)))", "step"),
                ("w2 = pickle.loads(pickle.dumps(w))", "pickle"),
                ("w.metrics(0)", "metrics"),
                ("w.configure_task([1], max_episode_steps=5, leader_delay=10000)", "task"),
                ("shoal.World.from_toml(shoal.World('paper').scenario_toml, 3000)", "from_toml"),
            ]
        )
        src = f"with tight({extra}):\n    {call}"
        return {"src": src, "kind": "hostile", "tag": f"pressure:{label}"}

    def env_stmt(self) -> dict[str, Any]:
        """The Gymnasium / PettingZoo layers with hostile keyword arguments and actions."""
        r = self.rng
        pools = {
            "scenario": ["'paper'", "'still_water'", "'paper_wrench'", "'nope'", "5"],
            "learned": [
                "('follower_0',)",
                "('follower_1',)",
                "('leader',)",
                "'all'",
                "()",
                "('follower_0', 'follower_0')",
                "['follower_1']",
                "None",
                "'follower_0'",
            ],
            "others": ["'pid'", "'adaptive_smc_mpc'", "'external'", "'bogus'", "None"],
            "action_mode": ["'residual'", "'absolute'", "'bogus'", "None"],
            "residual_scale": ["0.0", "float('nan')", "-1.0", "1e300", "'a'", "True"],
            "max_episode_steps": ["1", "0", "-1", "2**64", "1.5", "True", "None", "10**12"],
            "observation_noise": ["0.1", "float('nan')", "-1.0", "1e300", "float('inf')"],
            "leader_delay": ["1", "10**9", "-1", "1.5", "True", "2**64", "100"],
            "start_offset": ["1.0", "float('nan')", "-1.0", "1e300", "1e6"],
            "path_shift": ["1.0", "float('nan')", "1e300", "1e6"],
            "flow_speed": [
                "(0.5, 1.5)",
                "(float('nan'), 1.0)",
                "(2.0, 1.0)",
                "(1e300, 1e300)",
                "(1.0,)",
                "'x'",
                "(-1.0, 1.0)",
            ],
            "disturbance_scale": ["(0.5, 1.5)", "(float('nan'), 1.0)", "(0.0, 1e300)"],
            "model_error": ["(0.0, 0.3)", "(-1.0, 1.0)", "(float('inf'), 0.0)", "(0.9, 0.99)"],
            "reward_weights": [
                "{'formation': float('nan')}",
                "{'bogus': 1}",
                "None",
                "{'collision': 1e300}",
                "5",
            ],
            "threads": ["1", "0", "10**6", "-1"],
        }
        keys = r.sample(sorted(pools), r.choice([1, 1, 2, 3]))
        kw = ", ".join(f"{k}={r.choice(pools[k])}" for k in keys)
        tag = "env:" + ",".join(keys)
        api = r.choice(["gym", "gym", "vec", "pz"])
        if api == "gym":
            make = f"gymnasium.make('shoal/Formation-v1', disable_env_checker=True, {kw})"
        elif api == "vec":
            make = (
                f"gymnasium.make_vec('shoal/Formation-v1', num_envs=2, "
                f"vectorization_mode='vector_entry_point', {kw})"
            )
        else:
            make = f"shoal.formation_v1.parallel_env({kw})"
        action, alabel = r.choice(
            [
                ("lambda s: np.zeros(s.shape, np.float32)", "zeros"),
                ("lambda s: np.full(s.shape, np.nan, np.float32)", "nan"),
                ("lambda s: np.full(s.shape, 1e30)", "huge"),
                ("lambda s: s.sample()", "sample"),
                ("lambda s: np.zeros(s.shape[:-1])", "shape"),
                ("lambda s: [0.0] * 3", "list"),
                ("lambda s: None", "None"),
            ]
        )
        src = f"roll({make}, {action}, steps={r.choice([1, 3, 10])})"
        return {"src": src, "kind": "hostile", "tag": f"{tag}:{api}:{alabel}"}

    # -- pickle cases --------------------------------------------------------------------------

    def _pickle_doc(self, key: str, setup: list[str]) -> dict[str, Any]:
        """The state JSON the setup statements produce (built once per kind of setup: the
        structure does not depend on the seed)."""
        if key not in self.pickle_shapes:
            import numpy as np
            import shoal

            ns: dict[str, Any] = {"np": np, "shoal": shoal}
            for s in setup:
                exec(s, ns)
            self.pickle_shapes[key] = json.loads(ns["w"].__reduce__()[1][1])
        return self.pickle_shapes[key]

    def pickle_case(self) -> dict[str, Any]:
        r = self.rng
        scen = r.choice(self.presets)
        n = r.choice([1, 2, 3])
        ctl = r.choice([None, None, None, "adaptive_smc_mpc", "pid"])
        steps = r.choice([0, 1, 3, 10])
        task = scen != "still_water" and r.random() < 0.3
        setup = [f"w = shoal.World({scen!r}, {n}" + (f", controllers={ctl!r})" if ctl else ")")]
        setup.append("E, V, A = w.num_envs, w.num_vehicles, w.action_dim")
        reset = r.random() < 0.9
        if reset:
            setup.append(f"w.reset(seed={r.randrange(1000)})")
            if steps:
                setup.append(f"for _ in range({steps}): w.step(np.zeros((E, V, A)))")
        if task:
            setup.append("w.configure_task([1], max_episode_steps=4)")
            if reset:
                setup.append("w.task_reset(seed=3)")
                setup.append("w.task_step(np.zeros((E, 1, A)))")
        shape_setup = [setup[0], setup[1], "w.reset(seed=0)", "w.step(np.zeros((E, V, A)))"]
        if task:
            shape_setup += ["w.configure_task([1], max_episode_steps=4)", "w.task_reset(seed=3)"]
        doc = self._pickle_doc("\n".join(shape_setup), shape_setup)
        code = [{"src": s, "kind": "setup"} for s in setup]
        code.append({"src": "ctor, (T, J, TH) = w.__reduce__()", "kind": "setup"})
        code.append({"src": "d = json.loads(J)", "kind": "setup"})
        tags: list[str] = []
        untampered = r.random() < 0.1
        if not untampered:
            for _ in range(r.choice([1, 1, 2, 3])):
                src, tag = self.tamper(doc)
                code.append({"src": src, "kind": "tamper"})
                tags.append(tag)
        code.append({"src": "J2 = json.dumps(d)", "kind": "setup"})
        if not untampered and r.random() < 0.15:
            src, tag = r.choice(
                [
                    ("J2 = J2[: len(J2) // 2]", "json:truncate"),
                    ("J2 = J2.replace('0.0', '1e999', 1)", "json:1e999"),
                    ("J2 = J2.replace('\"Running\"', '\"Bogus\"', 1)", "json:status"),
                    ("J2 = J2 + ' '", "json:trailing"),
                    ("J2 = J2.replace('[', '[' * 10**5, 1)", "json:deep"),
                    (
                        "T = shoal.World(" + repr(r.choice(self.presets)) + ").scenario_toml",
                        "swap_scenario",
                    ),
                    ("TH = " + r.choice(["0", "-1", "10**6", "2**64", "'1'", "True"]), "threads"),
                    (
                        "T = T.replace('[[vehicles]]', "
                        "'[[vehicles]]\\ncontroller = \"adaptive_smc_mpc\"')",
                        "scenario:mpc",
                    ),
                ]
            )
            code.append({"src": src, "kind": "tamper"})
            tags.append(tag)
        elif not untampered and r.random() < 0.2:
            other = r.choice(self.presets)
            code.append({"src": f"T = shoal.World({other!r}).scenario_toml", "kind": "tamper"})
            tags.append(f"swap_scenario:{other}")
        code.append({"src": "w2 = ctor(T, J2, TH)", "kind": "setup"})
        code.append(
            {"src": "E2, V2, A2 = w2.num_envs, w2.num_vehicles, w2.action_dim", "kind": "setup"}
        )
        if untampered and reset:
            code.append(
                {
                    "src": "same_next(w, w2, np.random.default_rng(5).uniform(-1, 1, "
                    "(E, V, A)) * w.action_limit)",
                    "kind": "check",
                }
            )
        code.append({"src": "w2.state()", "kind": "check"})
        for _ in range(r.choice([1, 2, 5])):
            code.append({"src": "w2.step(np.zeros((E2, V2, A2)))", "kind": "check"})
        code.append({"src": "w2.metrics(0)", "kind": "check"})
        code.append({"src": "diag(w2)", "kind": "check"})
        if task:
            code.append({"src": "w2.task_observe()", "kind": "check"})
            code.append({"src": "w2.task_step(np.zeros((E2, 1, A2)))", "kind": "check"})
        code.append({"src": "pickle.loads(pickle.dumps(w2))", "kind": "check"})
        code.append({"src": "w2.reset(seed=1)", "kind": "check"})
        code.append({"src": "w2.step(np.zeros((E2, V2, A2)))", "kind": "check"})
        return {
            "target": "pickle",
            "id": self._id("pickle"),
            "vars": {},
            "code": code,
            "tags": tags or ["untampered"],
            "meta": {},
        }

    def tamper(self, doc: dict[str, Any]) -> tuple[str, str]:
        """One edit of the state dict ``d`` as a statement; and its tag."""
        r = self.rng
        paths = [p for p, _ in walk(doc)]
        path = list(r.choice(paths))
        # Prefer short paths now and then (whole sections, lists of envs/vehicles).
        if r.random() < 0.3 and len(path) > 2:
            path = path[: r.randrange(1, len(path))]
        ref = "d" + "".join(f"[{p!r}]" for p in path)
        v = _get(doc, path)
        label = path_label(path)
        choice = r.random()
        if isinstance(v, list) and choice < 0.5:
            if r.random() < 0.5:
                k = r.randrange(len(v)) if v else 0
                return f"{ref} = {ref}[:{k}]", f"shrink:{label}"
            # At most 1,000 entries: two dups of the same list would otherwise grow it 10,000×
            # and the harness's own json.dumps of it, not Shoal, would take the time.
            times = r.choice([2, 3, 100])
            return f"{ref} = ({ref} * {times})[:1000]", f"dup:{label}"
        if isinstance(path[-1], str) and choice < 0.6:
            return f"del {ref}", f"del:{label}"
        if isinstance(v, int | float) and not isinstance(v, bool):
            new = r.choice(
                [
                    "float('nan')",
                    "float('inf')",
                    "-1",
                    "-1.0",
                    "2**64",
                    "2**64 - 1",
                    "2**128",
                    "1e300",
                    "-1e300",
                    "0",
                    "1e18",
                    "2**63",
                    "10**9",
                    "3",
                    "0.5",
                    f"-{v!r}",
                    "5e-324",
                    "2**53 + 1",
                    "1.7976931348623157e308",
                    "-1.7976931348623157e308",
                    "1e6",
                    "-1e6",
                    "9.99e6",
                    "1e7",
                    "1e10",
                    "9.9e9",
                    "1.5706",
                    "-1.5706",
                    "2**128 - 1",
                    "2**128",
                    "2**127",
                    "100",
                    "64",
                ]
            )
            return f"{ref} = {new}", f"set:{label}={new}"
        if isinstance(v, str):
            new = r.choice(["'NonFinite'", "'PitchSingularity'", "'Bogus'", "''", "0", "None"])
            return f"{ref} = {new}", f"set:{label}={new}"
        new = r.choice(["None", "[]", "{}", "'x'", "0", "[0.0] * 6", "True", "[[]]"])
        return f"{ref} = {new}", f"set:{label}={new}"


def overlay_doc(seed: Seed, doc: dict[str, Any], ops: list[dict[str, Any]]) -> dict[str, Any]:
    """A short document ``base = "<preset>"`` plus only the regions the operations touched
    (tables key by key, arrays whole), which the core merges over the preset."""
    out: dict[str, Any] = {"base": seed.preset}
    for op in ops:
        path = list(op["path"])
        if op["op"] in ("vehicles",) or not path:
            if "vehicles" in doc:
                out["vehicles"] = doc["vehicles"]
            if not path and op["op"] == "gen":
                return {"base": seed.preset, **doc}
            continue
        # Cut at the first list index: arrays (of tables too) replace the base's whole.
        cut: list[Any] = []
        for p in path:
            if isinstance(p, int):
                break
            cut.append(p)
        if op["op"] == "del" and len(cut) == len(path):
            return {"base": seed.preset, **doc}  # a deletion cannot be written as an overlay
        try:
            v = _get(doc, cut)
        except KeyError:
            continue
        node = out
        for p in cut[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                break
        else:
            node[cut[-1]] = _copy(v)
    return out


def scenario_code(run: dict[str, Any]) -> list[dict[str, Any]]:
    """The statements of a scenario case: build, reset, step, look at everything."""
    n, seed, steps, via = run["num_envs"], run["seed"], run["steps"], run["via"]
    ctl = run.get("controllers")
    ctl_arg = f", controllers={ctl!r}" if ctl is not None else ""
    acts = {
        "zero": "np.zeros({s})",
        "random": "np.random.default_rng({i}).uniform(-2, 2, {s}) * LIM",
        "extreme": "np.full({s}, 1e300) * np.sign(np.random.default_rng({i}).uniform(-1, 1, {s}))",
        "float32": "np.random.default_rng({i}).uniform(-1, 1, {s}).astype(np.float32) * LIM",
    }[run["actions"]]
    code: list[dict[str, Any]] = []
    if via in ("gym", "vector"):
        code.append({"src": "path = write_tmp(TOML)", "kind": "setup"})
        act = "lambda s: np.zeros(s.shape, np.float32)"
        if run["actions"] != "zero":
            act = "lambda s: np.random.default_rng(0).uniform(-1, 1, s.shape)"
        if via == "gym":
            make = "gymnasium.make('shoal/Formation-v1', scenario=path, disable_env_checker=True)"
        else:
            make = (
                f"gymnasium.make_vec('shoal/Formation-v1', num_envs={n}, "
                "vectorization_mode='vector_entry_point', scenario=path)"
            )
        code.append({"src": f"env = {make}", "kind": "setup"})
        code.append({"src": f"roll(env, {act}, steps={steps})", "kind": "check"})
        return code
    code.append({"src": f"w = shoal.World.from_toml(TOML, num_envs={n}{ctl_arg})", "kind": "setup"})
    code.append(
        {
            "src": "E, V, A, LIM = w.num_envs, w.num_vehicles, w.action_dim, w.action_limit",
            "kind": "setup",
        }
    )
    if via == "task":
        code.append({"src": "w.configure_task([1], max_episode_steps=3)", "kind": "setup"})
        code.append({"src": f"w.task_reset(seed={seed})", "kind": "check"})
        for i in range(steps):
            a = acts.format(s="(E, 1, A)", i=i).replace(" * LIM", "")
            code.append({"src": f"w.task_step({a})", "kind": "check"})
        code.append({"src": "w.task_observe()", "kind": "check"})
    else:
        code.append({"src": f"w.reset(seed={seed})", "kind": "check"})
        for i in range(steps):
            code.append({"src": f"w.step({acts.format(s='(E, V, A)', i=i)})", "kind": "check"})
    code.append({"src": "w.metrics(E - 1)", "kind": "check"})
    code.append({"src": "diag(w)", "kind": "check"})
    if via == "pickle":
        code.append({"src": "w2 = pickle.loads(pickle.dumps(w))", "kind": "check"})
        code.append({"src": "same_next(w, w2, np.zeros((E, V, A)))", "kind": "check"})
    act = acts.format(s="(E, V, A)", i=99)
    if via == "kernel":
        kernel, tol = run.get("kernel", ("scalar", 0.0))
        code.append({"src": f"same_kernels(w, {kernel!r}, {act}, 3, tol={tol})", "kind": "check"})
    if via == "replay":
        code.append({"src": f"same_replay(w, {seed}, {act}, 3)", "kind": "check"})
    if via == "batch":
        code.append({"src": f"same_batch(TOML, E, {seed % 2**32}, {act}, 3)", "kind": "check"})
    return code
