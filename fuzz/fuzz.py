"""Seeded fuzzers of Shoal: scenario TOML, the binding's arguments, and pickled state.

    python fuzz/fuzz.py --seconds 300 --seed 0 --target all --dir out/fuzz

Cases run one at a time in worker processes (``worker.py``, ``--workers``, one per core up to
4) under an address-space limit (``--memory-mb``); this process watches each case with a
timeout, so a hang (> ``--timeout`` s) or a crash (abort, segfault) is recorded with the
statement it happened in, and the worker restarted. Outcomes:

* OK, OK_DIVERGED (an env flagged non-finite / pitch singularity), CLEAN_ERROR (ScenarioError,
  SimulationError, ValueError, TypeError, OverflowError, MemoryError with a message),
  NOTE_NAN_PASSTHROUGH (a query given NaN returned NaN): fine.
* BUG_PANIC (pyo3 PanicException), BUG_EXCEPTION (any other exception), BUG_NO_MESSAGE,
  BUG_NONFINITE (NaN/inf in a running env's state, observation, reward, info or metrics),
  BUG_MISMATCH (a pickled copy, another kernel, another batch size or a replay with the same
  seed does not give the same state), BUG_HANG, BUG_CRASH.

The seed corpus (``--corpus``, the committed ``fuzz/corpus/``) is replayed first and seeds the
mutations; it is only read. A run writes under ``--dir`` (``$FUZZ_DIR``, default ``out/fuzz``,
git-ignored): inputs with a new outcome signature (class, exception, coarse message) to
``DIR/corpus/`` (replayed by later runs with the same ``--dir``), and each distinct bug,
minimised after the run, to ``DIR/crashes/`` (``--crashes``) as the case (JSON), a reproducer
(``.py``) and, for scenarios, its TOML.
Exit status 1 when a bug was found.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import random
import re
import selectors
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

import gen  # noqa: E402
import worker as worker_mod  # noqa: E402

TARGETS = ("scenario", "binding", "pickle")
TARGET_WEIGHTS = {"scenario": 0.65, "binding": 0.2, "pickle": 0.15}
DEFAULT_RUN = {
    "num_envs": 1,
    "seed": 0,
    "steps": 2,
    "actions": "random",
    "via": "world",
    "controllers": None,
}
_PANIC = re.compile(r"panicked at ([^\n]+?:\d+:\d+):\n([^\n]*)")
_STMT = re.compile(r"^--- stmt (\d+)$", re.M)
_STMT_LINE = re.compile(r"^--- stmt \d+\n", re.M)


class WorkerError(RuntimeError):
    """The worker could not be started (e.g. ``import shoal`` fails during a rebuild)."""


class Worker:
    """One worker process; up to ``depth`` cases queued (the next one waits in its stdin while
    the current one runs, so generating cases here overlaps with running them there)."""

    def __init__(self, memory_mb: int, log_dir: Path, index: int = 0, depth: int = 2) -> None:
        self.memory_mb = memory_mb
        self.proc: subprocess.Popen[bytes] | None = None
        self.err_path = log_dir / f"worker-{index}-stderr.log"
        self.err: Any = None
        self.buf = b""
        self.starts = 0
        self.offset = 0
        self.runs = 0
        self.depth = depth
        self.inflight: deque[tuple[dict[str, Any], float]] = deque()
        self.last_done = time.monotonic()

    # -- process -----------------------------------------------------------------------------

    def start(self) -> None:
        env = dict(os.environ)
        env.update(
            {
                "RUST_BACKTRACE": "0",
                "OPENBLAS_NUM_THREADS": "1",
                "OMP_NUM_THREADS": "1",
                "PYTHONWARNINGS": "ignore",
                "PYTHONFAULTHANDLER": "1",
            }
        )
        self.err_path.write_bytes(b"")
        self.err = open(self.err_path, "ab")  # noqa: SIM115 - held for the worker's life
        self.proc = subprocess.Popen(
            [sys.executable, str(HERE / "worker.py"), "--memory-mb", str(self.memory_mb)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.err,
            cwd=REPO,
            env=env,
        )
        self.buf = b""
        self.offset = 0
        self.starts += 1
        line = self._readline(180.0)
        if not line:
            self.kill()
            raise WorkerError(f"worker did not start: {self._stderr_tail()}")
        msg = json.loads(line)
        if not msg.get("ready"):
            self.kill()
            raise WorkerError(f"worker could not import shoal: {msg.get('error')}")
        self.last_done = time.monotonic()

    def kill(self) -> None:
        if self.proc is not None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            self.proc.wait()
            self.proc = None
        if self.err is not None:
            self.err.close()
            self.err = None

    def fileno(self) -> int:
        assert self.proc is not None and self.proc.stdout is not None
        return self.proc.stdout.fileno()

    def _readline(self, timeout: float) -> str | None:
        """A line from the worker; '' on EOF, None on timeout."""
        deadline = time.monotonic() + timeout
        with selectors.DefaultSelector() as sel:
            sel.register(self.fileno(), selectors.EVENT_READ)
            while b"\n" not in self.buf:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    return None
                chunk = os.read(self.fileno(), 1 << 20)
                if not chunk:
                    return ""
                self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line.decode("utf-8", "replace")

    def _stderr_tail(self, n: int = 4000) -> str:
        with contextlib.suppress(OSError), open(self.err_path, "rb") as f:
            return f.read().decode("utf-8", "replace")[-n:]
        return ""

    def _stderr_for(self, case: dict[str, Any]) -> str:
        """What the worker wrote to stderr while running ``case`` (between its markers)."""
        try:
            with open(self.err_path, "rb") as f:
                f.seek(self.offset)
                data = f.read().decode("utf-8", "replace")
        except OSError:
            return ""
        marker = f"=== case {case.get('id')} run {case.get('run')}\n"
        i = data.find(marker)
        if i < 0:
            return data[-4000:]
        j = data.find("=== case ", i + len(marker))
        if j >= 0:
            self.offset += len(data[:j].encode("utf-8"))
            return data[i + len(marker) : j][-4000:]
        return data[i + len(marker) :][-4000:]

    # -- cases -------------------------------------------------------------------------------

    def send(self, case: dict[str, Any]) -> bool:
        """Queue a case; False if the worker's stdin is gone (it died: see ``readable``)."""
        if self.proc is None:
            self.start()
        assert self.proc is not None and self.proc.stdin is not None
        self.runs += 1
        case["run"] = self.runs  # a unique stderr marker, even for the same case run again
        try:
            self.proc.stdin.write((json.dumps(case) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            return False
        self.inflight.append((case, time.monotonic()))
        return True

    def head_deadline(self, timeout: float) -> float:
        """When the oldest queued case times out (it started when the one before ended)."""
        return max(self.inflight[0][1], self.last_done) + timeout

    def readable(self) -> tuple[list[tuple[dict[str, Any], dict[str, Any]]], list[Any]]:
        """Read what the worker wrote: finished (case, result) pairs, and the cases lost if it
        died (to run again)."""
        chunk = b""
        with contextlib.suppress(OSError):
            chunk = os.read(self.fileno(), 1 << 20)
        done = []
        if chunk:
            self.buf += chunk
            while b"\n" in self.buf and self.inflight:
                line, self.buf = self.buf.split(b"\n", 1)
                case, _ = self.inflight.popleft()
                self.last_done = time.monotonic()
                done.append((case, self._result(case, line.decode("utf-8", "replace"))))
            return done, []
        return self._died(None)

    def timed_out(self, timeout: float) -> tuple[list[Any], list[Any]]:
        return self._died(timeout)

    def _died(self, timeout: float | None) -> tuple[list[Any], list[Any]]:
        if not self.inflight:
            self.kill()
            return [], []
        case, _ = self.inflight.popleft()
        lost = [c for c, _ in self.inflight]
        self.inflight.clear()
        secs = time.monotonic() - max(self.last_done, 0.0)
        if timeout is not None:
            tail = self._stderr_for(case)
            self.kill()
            res: dict[str, Any] = {
                "outcome": "BUG_HANG",
                "secs": secs,
                "reason": f"no answer within {timeout:.0f} s",
                "stderr": tail,
            }
        else:
            rc = self.proc.wait() if self.proc is not None else 0
            tail = self._stderr_for(case)
            self.kill()
            sig = -rc if rc < 0 else None
            name = signal.Signals(sig).name if sig else f"exit status {rc}"
            res = {
                "outcome": "BUG_CRASH",
                "secs": secs,
                "signal": name,
                "stderr": tail,
                "reason": f"worker died ({name}): {_first_error_line(tail)}",
            }
        stmts = _STMT.findall(tail)
        if stmts:
            res["stmt"] = int(stmts[-1])
        self.last_done = time.monotonic()
        return [(case, res)], lost

    def _result(self, case: dict[str, Any], line: str) -> dict[str, Any]:
        res = json.loads(line)
        res["stderr"] = _STMT_LINE.sub("", self._stderr_for(case))[-3000:]
        m = _PANIC.search(res["stderr"])
        if m:
            res["panic_at"], res["panic_msg"] = m.group(1), m.group(2)
        return res

    def run(self, case: dict[str, Any], timeout: float) -> dict[str, Any]:
        """Run one case synchronously (nothing else queued)."""
        assert not self.inflight
        if not self.send(case):
            self.inflight.append((case, time.monotonic()))
            return self._died(None)[0][0][1]
        while True:
            left = self.head_deadline(timeout) - time.monotonic()
            with selectors.DefaultSelector() as sel:
                sel.register(self.fileno(), selectors.EVENT_READ)
                ready = sel.select(max(left, 0.0))
            if not ready:
                return self.timed_out(timeout)[0][0][1]
            done, _ = self.readable()
            if done:
                return done[0][1]


def _first_error_line(text: str) -> str:
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith(("=== case", "--- stmt")):
            continue
        if "panicked at" in s or "memory allocation" in s or "fatal" in s.lower() or "error" in s:
            return s[:200]
    lines = [s for s in text.splitlines() if s.strip() and not s.startswith(("===", "---"))]
    return lines[-1][:200] if lines else "(no output)"


# ----------------------------------------------------------------------------------------------
# Signatures.


def _method(src: str) -> str:
    m = re.search(r"\.(\w+)\(", src)
    return m.group(1) if m else src.split("=")[0].strip()[:30]


def bug_signature(case: dict[str, Any], res: dict[str, Any]) -> str:
    out = res["outcome"]
    stmt = res.get("stmt", -1)
    src = case["code"][stmt]["src"] if 0 <= stmt < len(case["code"]) else ""
    if out == "BUG_PANIC":
        where = res.get("panic_at") or worker_mod.normalize(res.get("msg", ""))
        return f"PANIC|{where}"
    if out == "BUG_EXCEPTION":
        # Where it was raised (the innermost frame) names the bug better than the call did.
        frames = re.findall(r'File "([^"]+)", line (\d+)', res.get("traceback", ""))
        where = f"{Path(frames[-1][0]).name}:{frames[-1][1]}" if frames else _method(src)
        return f"EXC|{res.get('exc')}|{where}|{worker_mod.normalize(res.get('msg', ''))}"
    if out == "BUG_NO_MESSAGE":
        return f"NOMSG|{res.get('exc')}|{_method(src)}"
    if out == "BUG_NONFINITE":
        where = re.sub(r"`[^`]*`", "", res.get("reason", ""))
        where = re.sub(r"\[\d+\]", "[N]", where)
        return f"NONFINITE|{_method(src)}|{worker_mod.normalize(where)}"
    if out == "BUG_MISMATCH":
        return f"MISMATCH|{worker_mod.normalize(res.get('msg', ''))}"
    if out == "BUG_CRASH":
        return f"CRASH|{res.get('signal')}|{worker_mod.normalize(_first_error_line(res.get('stderr', '')))}"  # noqa: E501
    if out == "BUG_HANG":
        return f"HANG|{case['target']}|{','.join(sorted(case.get('tags', [])))[:120]}"
    return f"{out}|{res.get('exc')}"


def features(case: dict[str, Any]) -> str:
    """A coarse description of what an OK case exercised (for the corpus)."""
    if case["target"] != "scenario":
        return ""
    text = case["vars"].get("TOML", "")
    try:
        import tomllib

        doc = tomllib.loads(text)
    except Exception:
        return "unparsable"

    def kind(section: str, key: str = "kind") -> str:
        v = doc.get(section)
        return str(v.get(key, "-")) if isinstance(v, dict) else "-"

    return "|".join(
        [kind("flow"), kind("path"), kind("actuation", "mode"), kind("formation", "anchor")]
    )


def corpus_signatures(case: dict[str, Any], res: dict[str, Any]) -> list[str]:
    t = case["target"]
    sigs = [f"{t}|{res['outcome']}|{res.get('exc', '')}|{worker_mod.normalize(res.get('msg', ''))}"]
    sigs += [f"{t}|err|{e}" for e in res.get("errors", [])]
    if res["outcome"] in ("OK", "OK_DIVERGED"):
        sigs.append(f"{t}|{res['outcome']}|{features(case)}")
    return sigs


def _hash(text: str) -> str:
    return hashlib.sha1(text.encode("utf-8", "replace")).hexdigest()[:12]


# ----------------------------------------------------------------------------------------------
# Reproducers.


_CHECK_SOURCE = '''
def check(value):
    """Raise if a float in value is not finite."""
    if isinstance(value, dict):
        value = list(value.values())
    if isinstance(value, list | tuple):
        return [check(v) for v in value]
    a = np.asarray(value)
    if a.dtype.kind in "fc" and not np.isfinite(a).all():
        raise AssertionError(f"not finite: {value}")
'''


def _helpers_for(text: str) -> list[str]:
    """The worker helpers a reproducer's statements use, with what they use in turn."""
    import ast

    source = "class InvariantError(AssertionError):\n    pass\n" + _CHECK_SOURCE
    source += worker_mod.HELPER_SOURCE
    tree = ast.parse(source)
    defs = {
        n.name: ast.get_source_segment(source, n) or ""
        for n in tree.body
        if isinstance(n, ast.FunctionDef | ast.ClassDef)
    }
    used: list[str] = []
    pending = [text]
    while pending:
        chunk = pending.pop()
        for name, src in defs.items():
            if name not in used and re.search(rf"\b{name}\b", chunk):
                used.append(name)
                pending.append(src)
    return [line for name in defs if name in used for line in ["", "", defs[name]]]


def reproducer(case: dict[str, Any], res: dict[str, Any]) -> str:
    code = case["code"]
    text = "\n".join(s["src"] for s in code)
    lines = [
        "# Reproducer written by fuzz/fuzz.py",
        f"# outcome: {res.get('outcome')}: {res.get('reason', '')[:300]}",
    ]
    lines += [
        "import json",
        "import math",
        "import os",
        "import pickle",
        "import tempfile",
        "",
        "import numpy as np",
        "",
        "import shoal",
    ]
    if "gymnasium" in text:
        lines.insert(lines.index("import numpy as np"), "import gymnasium")
    if "formation_v1" in text:
        lines.append("import shoal.formation_v1")
    lines += _helpers_for(text)
    lines.append("")
    toml_text = case.get("vars", {}).get("TOML")
    if toml_text is not None:
        if "'''" not in toml_text and "\\" not in toml_text and len(toml_text) < 20000:
            lines.append("TOML = '''" + toml_text + "'''")
        else:
            lines.append(f"TOML = {toml_text!r}")
    bug = res.get("stmt", len(code) - 1)
    for i, st in enumerate(code):
        src = st["src"]
        if i == bug:
            try:
                compile(src, "<bug>", "eval")
                lines.append(f"out = {src}  # <- {res.get('outcome')}")
                lines.append("print(out)")
            except SyntaxError:
                lines.append(f"{src}  # <- {res.get('outcome')}")
            break
        if st.get("kind") in ("hostile", "hostile_nan", "tamper"):
            lines.append("try:")
            lines.append(textwrap.indent(src, "    "))
            lines.append(
                "except (ValueError, TypeError, OverflowError, MemoryError, "
                "RuntimeError, KeyError, IndexError) as e:"
            )
            lines.append("    print('clean error:', type(e).__name__, e)")
        else:
            lines.append(src)
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------


class Fuzzer:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        # The seed corpus (the committed fuzz/corpus) is only read; what a run finds goes to
        # --dir: new corpus inputs to DIR/corpus (read too: they seed later runs), bugs to
        # DIR/crashes (or --crashes).
        self.seed_corpus = Path(args.corpus) if args.corpus else None
        out = Path(args.dir)
        self.corpus = None if args.no_keep else out / "corpus"
        self.crashes = Path(args.crashes) if args.crashes else out / "crashes"
        self.crashes.mkdir(parents=True, exist_ok=True)
        if self.corpus is not None:
            self.corpus.mkdir(parents=True, exist_ok=True)
        self.log_dir = Path(tempfile.mkdtemp(prefix="shoal-fuzz-"))
        self.workers = [Worker(args.memory_mb, self.log_dir, i) for i in range(args.workers)]
        self.worker = self.workers[0]  # the one that replays and minimises
        self.gen = gen.Generator(args.seed, self.corpus_folders())
        self.rng = random.Random(args.seed ^ 0x5F3759DF)
        self.counts: dict[str, Counter[str]] = {t: Counter() for t in TARGETS}
        self.secs: Counter[str] = Counter()
        self.seen: set[str] = set()
        self.bugs: dict[str, dict[str, Any]] = {}
        self.banned: set[str] = set()
        self.internal: list[str] = []
        self.kept = 0
        self.slowest: list[tuple[float, str, str]] = []
        self.targets = list(TARGETS) if args.target == "all" else [args.target]
        self.elapsed = 0.0

    # -- running -----------------------------------------------------------------------------

    def _retrying(self, fn: Any) -> Any:
        for attempt in range(20):
            try:
                return fn()
            except WorkerError as e:
                if attempt == 19:
                    raise
                print(f"[fuzz] {e}; retrying in 30 s", file=sys.stderr, flush=True)
                time.sleep(30)
        raise AssertionError("unreachable")

    def run_case(self, case: dict[str, Any], record: bool = True) -> dict[str, Any]:
        res = self._retrying(lambda: self.worker.run(case, self.args.timeout))
        if record:
            self.record(case, res)
        return res

    def record(self, case: dict[str, Any], res: dict[str, Any]) -> None:
        t = case["target"]
        stmt = res.get("stmt")
        hung = res["outcome"] in ("BUG_HANG", "BUG_CRASH")
        if hung and isinstance(stmt, int) and 0 <= stmt < len(case["code"]):
            src = " ".join(case["code"][stmt]["src"].split())
            res["reason"] += f" (in `{src[:150]}`)"
        self.counts[t][res["outcome"]] += 1
        self.secs[t] += res.get("secs", 0.0)
        self.slowest.append((res.get("secs", 0.0), case["id"], res["outcome"]))
        self.slowest = sorted(self.slowest, reverse=True)[:5]
        out = res["outcome"]
        if out == "INTERNAL":
            self.internal.append(f"{case['id']}: {res.get('reason')}")
        if out.startswith("BUG"):
            self.record_bug(case, res)
            if out in ("BUG_HANG", "BUG_CRASH"):
                self.banned.update(case.get("tags", []))
        elif self.corpus is not None:
            new = [s for s in corpus_signatures(case, res) if s not in self.seen]
            self.seen.update(new)
            if new and self.kept_files() < self.args.corpus_max:
                self.keep(case)

    def corpus_folders(self) -> list[Path]:
        """The folders whose inputs are replayed and seed the mutations: the seed corpus,
        then this --dir's kept inputs."""
        folders = [self.seed_corpus, self.corpus]
        seen: list[Path] = []
        for f in folders:
            if f is not None and f.is_dir() and all(f.resolve() != g.resolve() for g in seen):
                seen.append(f)
        return seen

    def in_seed_corpus(self, name: str) -> bool:
        return self.seed_corpus is not None and (self.seed_corpus / name).exists()

    def kept_files(self) -> int:
        return sum(1 for _ in self.corpus.iterdir()) if self.corpus else 0

    def keep(self, case: dict[str, Any]) -> None:
        assert self.corpus is not None
        if case["target"] == "scenario":
            text = case["vars"]["TOML"]
            if len(text) > 50_000:
                return
            path = self.corpus / f"scenario-{_hash(text)}.toml"
            if not path.exists() and not self.in_seed_corpus(path.name):
                path.write_text(text, encoding="utf-8")
                self.gen.add_corpus(case)
                self.kept += 1
        else:
            body = {k: case[k] for k in ("target", "code", "vars", "tags")}
            text = json.dumps(body, indent=1)
            if len(text) > 50_000:
                return
            path = self.corpus / f"{case['target']}-{_hash(text)}.json"
            if not path.exists() and not self.in_seed_corpus(path.name):
                path.write_text(text + "\n", encoding="utf-8")
                self.kept += 1

    def record_bug(self, case: dict[str, Any], res: dict[str, Any]) -> None:
        sig = bug_signature(case, res)
        entry = self.bugs.get(sig)
        if entry is None:
            self.bugs[sig] = {"count": 1, "case": case, "res": res, "minimized": None}
            self.write_bug(sig, case, res)
            print(
                f"[fuzz] BUG {res['outcome']}: {res.get('reason', '')[:160]}  ({case['id']})",
                file=sys.stderr,
                flush=True,
            )
        else:
            entry["count"] += 1

    def write_bug(self, sig: str, case: dict[str, Any], res: dict[str, Any]) -> Path:
        stem = self.crashes / f"{res['outcome'].lower()}-{_hash(sig)}"
        with open(f"{stem}.json", "w", encoding="utf-8") as f:
            json.dump({"signature": sig, "result": res, "case": case}, f, indent=1, default=str)
        if case["target"] == "scenario":
            Path(f"{stem}.toml").write_text(case["vars"]["TOML"], encoding="utf-8")
        Path(f"{stem}.py").write_text(reproducer(case, res), encoding="utf-8")
        return stem

    def generate(self, target: str) -> dict[str, Any]:
        make = {
            "scenario": self.gen.scenario_case,
            "binding": self.gen.binding_case,
            "pickle": self.gen.pickle_case,
        }[target]
        for _ in range(100):
            try:
                case = make()
            except Exception as e:  # a generator bug: note it, try again
                self.internal.append(f"generator: {e!r}")
                continue
            if not self.banned.intersection(case.get("tags", [])):
                return case
        return make()

    def replay_corpus(self, deadline: float) -> None:
        files = [f for folder in self.corpus_folders() for f in sorted(folder.iterdir())]
        for f in files:
            if time.monotonic() > deadline:
                return
            try:
                if f.suffix == ".toml":
                    seed = gen.Seed(f.name, {}, "corpus", None)
                    case = {
                        "target": "scenario",
                        "id": f"corpus:{f.name}",
                        "vars": {"TOML": f.read_text(encoding="utf-8")},
                        "code": gen.scenario_code(DEFAULT_RUN),
                        "tags": [f"corpus:{f.name}"],
                        "meta": {"seed": seed.name, "ops": [], "run": DEFAULT_RUN},
                    }
                elif f.suffix == ".json":
                    case = json.loads(f.read_text(encoding="utf-8"))
                    case["id"] = f"corpus:{f.name}"
                    case.setdefault("meta", {})
                    case.setdefault("vars", {})
                else:
                    continue
            except (OSError, ValueError):
                continue
            if case.get("target") in self.targets:
                self.run_case(case)

    def loop(self) -> None:
        """Fuzz until the deadline: each worker has two cases queued (the next one is generated
        while the worker runs the current one); hangs and crashes restart that worker."""
        a = self.args
        t0 = time.monotonic()
        deadline = t0 + a.seconds
        self.replay_corpus(deadline)
        weights = [TARGET_WEIGHTS[t] for t in self.targets]
        last_report = time.monotonic()
        retry: deque[dict[str, Any]] = deque()
        for w in self.workers:
            w.last_done = time.monotonic()
        while True:
            for w in self.workers:
                while len(w.inflight) < w.depth and time.monotonic() < deadline:
                    if retry:
                        case = retry.popleft()
                    else:
                        case = self.generate(self.rng.choices(self.targets, weights)[0])
                    if not self._retrying(lambda w=w, c=case: w.send(c)):
                        retry.appendleft(case)
                        break
            busy = [w for w in self.workers if w.inflight]
            if not busy:
                if time.monotonic() >= deadline:
                    break
                continue
            first = min(w.head_deadline(a.timeout) for w in busy)
            with selectors.DefaultSelector() as sel:
                for w in busy:
                    sel.register(w.fileno(), selectors.EVENT_READ, w)
                events = sel.select(max(first - time.monotonic(), 0.0))
            for key, _ in events:
                done, lost = key.data.readable()
                retry.extend(lost)
                for case, res in done:
                    self.record(case, res)
            now = time.monotonic()
            for w in busy:
                if w.inflight and w.proc is not None and now >= w.head_deadline(a.timeout):
                    done, lost = w.timed_out(a.timeout)
                    retry.extend(lost)
                    for case, res in done:
                        self.record(case, res)
            if now - last_report > 30:
                last_report = now
                total = sum(sum(c.values()) for c in self.counts.values())
                nb = sum(b["count"] for b in self.bugs.values())
                print(
                    f"[fuzz] {now - t0:6.0f} s  {total} cases  {len(self.bugs)} "
                    f"distinct bugs ({nb} cases)  corpus +{self.kept}",
                    file=sys.stderr,
                    flush=True,
                )
        self.elapsed = time.monotonic() - t0

    # -- minimisation --------------------------------------------------------------------------

    def reproduces(self, case: dict[str, Any], sig: str) -> bool:
        res = self.run_case(case, record=False)
        return res["outcome"].startswith("BUG") and (
            bug_signature(case, res) == sig
            or (res["outcome"] in ("BUG_HANG", "BUG_CRASH") and sig.startswith(res["outcome"][4:]))
        )

    def minimize(self, sig: str, case: dict[str, Any], deadline: float) -> dict[str, Any]:
        meta = case.get("meta", {})
        seed = None
        if case["target"] == "scenario" and meta.get("ops") is not None:
            seed = next(
                (s for group in self.gen.seeds.values() for s in group if s.name == meta["seed"]),
                None,
            )
        if seed is not None:
            ops, run = list(meta["ops"]), dict(meta["run"])

            def build(o: list[dict[str, Any]], r: dict[str, Any], overlay: bool = False) -> Any:
                c = self.gen.scenario_from_ops(seed, o, r, overlay)
                c["tags"] = case.get("tags", [])  # keep the hang signature stable
                return c

            for i in reversed(range(len(ops))):
                if time.monotonic() > deadline:
                    break
                trial = ops[:i] + ops[i + 1 :]
                if self.reproduces(build(trial, run), sig):
                    ops = trial
            for key, value in (
                ("via", "world"),
                ("controllers", None),
                ("num_envs", 1),
                ("steps", 1),
                ("actions", "zero"),
                ("seed", 0),
            ):
                if time.monotonic() > deadline or run.get(key) == value:
                    continue
                trial_run = {**run, key: value}
                if self.reproduces(build(ops, trial_run), sig):
                    run = trial_run
            case = build(ops, run)
            if time.monotonic() < deadline:
                short = build(ops, run, overlay=True)
                if self.reproduces(short, sig):
                    case = short
        # Statements: cut after the bug, then drop each one that is not needed.
        res = self.run_case(case, record=False)
        stmt = res.get("stmt")
        code = list(case["code"])
        if isinstance(stmt, int) and 0 <= stmt < len(code) - 1:
            trial = {**case, "code": code[: stmt + 1]}
            if self.reproduces(trial, sig):
                code = trial["code"]
        i = len(code) - 2
        while i >= 0 and time.monotonic() < deadline:
            trial = {**case, "code": code[:i] + code[i + 1 :]}
            if self.reproduces(trial, sig):
                code = trial["code"]
            i -= 1
        case = {**case, "code": code}
        return case

    def minimize_all(self) -> None:
        deadline = time.monotonic() + self.args.minimize_seconds
        for sig, entry in self.bugs.items():
            if time.monotonic() > deadline:
                break
            try:
                small = self.minimize(sig, entry["case"], deadline)
            except WorkerError:
                break
            res = self.run_case(small, record=False)
            if res["outcome"].startswith("BUG"):
                entry["minimized"] = small
                entry["min_res"] = res
                stem = self.write_bug(sig, small, res)
                entry["path"] = f"{stem}.py"

    # -- report ----------------------------------------------------------------------------------

    def summary(self) -> int:
        print()
        print(
            f"Shoal fuzz: seed {self.args.seed}, {self.elapsed:.0f} s, worker started "
            f"{sum(w.starts for w in self.workers)} times ({len(self.workers)} workers)"
        )
        classes = [c for c in worker_mod.OUTCOMES if any(self.counts[t][c] for t in TARGETS)]
        header = f"{'target':<10}{'cases':>8}{'cases/s':>9}  " + "  ".join(classes)
        print(header)
        total = 0
        for t in self.targets:
            n = sum(self.counts[t].values())
            total += n
            rate = n / self.secs[t] if self.secs[t] else 0.0
            cells = "  ".join(f"{self.counts[t][c]:>{len(c)}}" for c in classes)
            print(f"{t:<10}{n:>8}{rate:>9.1f}  {cells}")
        print(f"{'all':<10}{total:>8}{total / max(self.elapsed, 1e-9):>9.1f}  (wall clock)")
        print(
            f"corpus: {self.kept} new inputs kept; slowest cases: "
            + ", ".join(f"{s:.2f} s {i} {o}" for s, i, o in self.slowest)
        )
        if self.internal:
            print(f"fuzzer-internal errors ({len(self.internal)}): {self.internal[:3]}")
        if not self.bugs:
            print("no bugs")
            return 0
        print(f"\nBUGS: {len(self.bugs)} distinct")
        for sig, e in sorted(self.bugs.items()):
            res = e.get("min_res") or e["res"]
            print(f"- [{res['outcome']}] x{e['count']}: {res.get('reason', '')[:200]}")
            print(f"    signature: {sig}")
            if res.get("panic_at"):
                print(f"    panic at {res['panic_at']}: {res.get('panic_msg', '')[:150]}")
            stem = self.crashes / f"{res['outcome'].lower()}-{_hash(sig)}"
            print(f"    reproducer: {e.get('path', f'{stem}.py')}")
        return 1

    def close(self) -> None:
        for w in self.workers:
            w.kill()


def main() -> int:
    p = argparse.ArgumentParser(description="Shoal's scenario, binding and pickle fuzzers")
    p.add_argument("--seconds", type=float, default=60.0, help="fuzzing time (after replay)")
    p.add_argument("--seed", type=int, default=None, help="RNG seed (default: from the clock)")
    p.add_argument("--target", choices=[*TARGETS, "all"], default="all")
    p.add_argument(
        "--corpus", default=str(HERE / "corpus"), help="seed corpus, only read ('' for none)"
    )
    p.add_argument(
        "--dir",
        default=os.environ.get("FUZZ_DIR") or str(REPO / "out" / "fuzz"),
        help="where a run writes: DIR/corpus (new inputs, read by later runs), DIR/crashes "
        "(default: $FUZZ_DIR or out/fuzz, git-ignored)",
    )
    p.add_argument("--crashes", default=None, help="bugs found (default: DIR/crashes)")
    p.add_argument("--no-keep", action="store_true", help="keep no new corpus inputs")
    p.add_argument("--corpus-max", type=int, default=400, help="cap on corpus files")
    p.add_argument("--timeout", type=float, default=10.0, help="a case slower than this hangs")
    p.add_argument("--memory-mb", type=int, default=4096, help="worker address-space limit")
    p.add_argument(
        "--workers", type=int, default=min(os.cpu_count() or 1, 4), help="worker processes"
    )
    p.add_argument(
        "--minimize-seconds",
        type=float,
        default=120.0,
        help="time to minimise the bugs found (after fuzzing)",
    )
    args = p.parse_args()
    if args.seed is None:
        args.seed = int(time.time()) % 100000
    fz = Fuzzer(args)
    try:
        fz.loop()
        fz.minimize_all()
        return fz.summary()
    finally:
        fz.close()


if __name__ == "__main__":
    sys.exit(main())
