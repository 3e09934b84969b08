"""The fuzzer's worker process: runs cases one by one and classifies each.

A case is a list of Python statements (built by ``gen.py``) run in one namespace with numpy,
shoal and a few helpers. The parent (``fuzz.py``) feeds cases as JSON lines on stdin and reads
one JSON line per case back; it watches for hangs and crashes, which this process cannot report
itself. Run standalone, ``python fuzz/worker.py --replay out/fuzz/crashes/X.json`` replays one case
in-process and prints its outcome.

Statement kinds:

* ``setup``: must succeed; a clean error here ends the case as CLEAN_ERROR.
* ``hostile``: may fail cleanly (the case goes on); ``hostile_nan`` also allows non-finite
  values in what it returns (NaN in, NaN out), which is reported as a NOTE.
* ``tamper``: editing the fuzzer's own data (the pickled state); any failure is ignored.
* ``check``: must succeed like ``setup`` but its result is checked for non-finite values too.

After every statement each World in the namespace is probed: its state must be finite in every
env whose status is running.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator
from typing import Any

OUTCOMES = (
    "OK",
    "OK_DIVERGED",
    "CLEAN_ERROR",
    "NOTE_NAN_PASSTHROUGH",
    "BUG_PANIC",
    "BUG_EXCEPTION",
    "BUG_NO_MESSAGE",
    "BUG_NONFINITE",
    "BUG_MISMATCH",
    "BUG_HANG",
    "BUG_CRASH",
    "INTERNAL",
)


class InvariantError(AssertionError):
    """A fuzzer invariant (e.g. a pickle round trip changes the next step) does not hold."""


def set_memory_limit(megabytes: int) -> None:
    """Cap the address space so allocation blow-ups fail here instead of on the machine."""
    if megabytes <= 0:
        return
    import resource

    limit = megabytes * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


# ----------------------------------------------------------------------------------------------
# Helpers the statements may use (also copied into the reproducers, see HELPER_SOURCE).

HELPER_SOURCE = '''
def ro(a):
    """A read-only view."""
    a = np.asarray(a).view()
    a.flags.writeable = False
    return a


def unaligned(shape, dtype=np.float64):
    """A float array whose data pointer is not aligned to its item size."""
    n = int(np.prod(shape)) if len(shape) else 1
    item = np.dtype(dtype).itemsize
    buf = np.zeros(n * item + 1, dtype=np.uint8)
    return np.frombuffer(buf.data, dtype=dtype, count=n, offset=1).reshape(shape)


class Sub(np.ndarray):
    """An ndarray subclass."""


def write_tmp(text, suffix=".toml"):
    """Write text to a fresh temporary file; return its path."""
    fd, path = tempfile.mkstemp(suffix=suffix, prefix=f"shoal-fuzz-{os.getpid()}-")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    return path


def _compare(s1, s2, what, tol=0.0):
    for k in s1:
        a, b = np.asarray(s1[k]), np.asarray(s2[k])
        if a.shape != b.shape:
            raise InvariantError(f"{what}: {k!r} shapes {a.shape} vs {b.shape}")
        if tol == 0.0 or a.dtype.kind not in "fc":
            if not np.array_equal(a, b, equal_nan=True):
                diff = np.argwhere(~((a == b) | (np.isnan(a) & np.isnan(b))) if a.dtype.kind
                                   in "fc" else a != b)
                raise InvariantError(f"{what}: {k!r} differs (first at {diff[0].tolist()})")
        elif not np.allclose(a, b, rtol=tol, atol=tol, equal_nan=True):
            err = float(np.nanmax(np.abs(a - b)))
            raise InvariantError(f"{what}: {k!r} differs by up to {err:.3g} (tolerance {tol})")


def same_kernels(w, kernel, actions, steps, tol=0.0):
    """A pickled copy of w on another physics kernel steps to the same state (bit for bit
    between lane kernels, within tol for the scalar reference model)."""
    w2 = pickle.loads(pickle.dumps(w))
    w2.kernel = kernel
    for _ in range(steps):
        s1, s2 = w.step(actions), w2.step(actions)
        _compare(s1, s2, f"kernel {w.kernel} vs {kernel}", tol)
    return s1


def same_batch(toml, n, seed, actions, steps, threads=2):
    """Env e of an n-env world (threads) reset with seeds [seed, seed + 1, ...] equals a
    one-env world reset with seed + e."""
    big = shoal.World.from_toml(toml, n, threads=threads)
    big.reset(seed=[seed + e for e in range(n)])
    for _ in range(steps):
        sb = big.step(actions)
    for e in range(n):
        one = shoal.World.from_toml(toml, 1, threads=1)
        one.reset(seed=seed + e)
        for _ in range(steps):
            so = one.step(actions[e : e + 1])
        _compare({k: v[e : e + 1] for k, v in sb.items()}, so, f"env {e} of {n} vs alone")
    return sb


def same_replay(w, seed, actions, steps):
    """Two resets with one seed give the same trajectory."""
    runs = []
    for _ in range(2):
        w.reset(seed=seed)
        for _ in range(steps):
            st = w.step(actions)
        runs.append(st)
    _compare(runs[0], runs[1], "replay with the same seed")
    return runs[1]


class tight:
    """Within the block, allow only ``extra_mb`` MiB of address space beyond what the process
    uses now (the soft RLIMIT_AS; restored after)."""

    def __init__(self, extra_mb):
        self.extra = extra_mb << 20

    def __enter__(self):
        import resource

        self.old = resource.getrlimit(resource.RLIMIT_AS)
        with open("/proc/self/statm") as f:
            size = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        hard = self.old[1]
        soft = size + self.extra
        if hard != resource.RLIM_INFINITY:
            soft = min(soft, hard)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))

    def __exit__(self, *exc):
        import resource

        resource.setrlimit(resource.RLIMIT_AS, self.old)
        return False


def diag(w):
    """Everything a World reports besides its state, keyed per env with the env status (so
    the checker allows NaN only in envs flagged as diverged)."""
    st = w.state()
    out = {"status": st["status"], "position": st["position"]}
    if all(w.expert):  # the expert is read only where it follows every vehicle
        out["expert"] = w.expert_action()
    out.update({f"control_{k}": v for k, v in w.control_info().items()})
    out.update({f"reference_{k}": v for k, v in w.references().items()})
    return out


def roll(env, act, steps=3):
    """Reset and step a Gymnasium, vector or PettingZoo parallel env until it ends; every
    observation, reward and info must be finite unless the info flags a divergence."""
    out = [env.reset(seed=1)]
    for _ in range(steps):
        if hasattr(env, "agents"):
            if not env.agents:
                break
            out.append(env.step({a: act(env.action_space(a)) for a in env.agents}))
        else:
            r = env.step(act(env.action_space))
            out.append(r)
            if not hasattr(env, "num_envs") and (r[2] or r[3]):
                break
    env.close()
    for o in out:
        check(o)


def same_next(w1, w2, actions):
    """Step two worlds with the same actions: the states must agree bit for bit."""
    s1, s2 = w1.step(actions), w2.step(actions)
    _compare(s1, s2, "pickled world vs the original")
    return s1
'''


def make_namespace() -> dict[str, Any]:
    import gymnasium
    import numpy as np
    import shoal

    ns: dict[str, Any] = {
        "np": np,
        "shoal": shoal,
        "json": json,
        "math": math,
        "os": os,
        "pickle": __import__("pickle"),
        "gymnasium": gymnasium,
        "tempfile": tempfile,
        "InvariantError": InvariantError,
        "check": check_finite,
    }
    import shoal.formation_v1

    exec(HELPER_SOURCE, ns)
    return ns


# ----------------------------------------------------------------------------------------------
# Classification.

_NUM = re.compile(r"-?\d+(\.\d+)?([eE][-+]?\d+)?")
_QUOTED = re.compile(r"\"[^\"]*\"|'[^']*'|`[^`]*`")


def normalize(msg: str) -> str:
    """A coarse form of an error message: numbers and quoted parts blanked, shortened."""
    msg = msg.strip().splitlines()[0] if msg.strip() else ""
    msg = _QUOTED.sub("Q", msg)
    msg = re.sub(r"/\S+", "P", msg)
    msg = _NUM.sub("N", msg)
    msg = re.sub(r"\b(nan|NaN|inf|-inf)\b", "N", msg)
    return msg[:90]


def clean_types() -> tuple[type[BaseException], ...]:
    import shoal

    return (
        shoal.ScenarioError,
        shoal.SimulationError,
        ValueError,
        TypeError,
        MemoryError,
        OverflowError,
    )


def _arrays(value: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    import numpy as np

    if isinstance(value, np.ndarray):
        yield prefix, value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _arrays(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            yield from _arrays(v, f"{prefix}[{i}]")
    elif isinstance(value, float | np.floating):
        yield prefix, np.asarray(value)


def nonfinite_in(value: Any) -> str | None:
    """Where a non-finite number is in ``value``, taking env status into account; or None.

    A state dict (``status`` key) or a task dict (``diverged`` key) may hold non-finite values
    in envs that are flagged; everything else must be finite.
    """
    import numpy as np

    if isinstance(value, dict) and "followers" in value and "collision_steps" in value:
        return _metrics_nulls(value)
    if isinstance(value, dict) and "status" in value and "position" in value:
        running = np.asarray(value["status"]) == 0
        return _masked(value, running, "state")
    if isinstance(value, dict) and "diverged" in value and "obs" in value:
        ok = ~np.asarray(value["diverged"], dtype=bool)
        st = value.get("state")
        if isinstance(st, dict) and "status" in st:
            ok &= np.asarray(st["status"]) == 0
        return _masked(value, ok, "task")
    if isinstance(value, tuple) and len(value) in (2, 5) and isinstance(value[-1], dict):
        # A Gymnasium reset or step: (obs, info) or (obs, reward, term, trunc, info).
        info = value[-1]
        if bool(np.any(info.get("diverged", False))):
            return None
        if any(isinstance(v, dict) and np.any(v.get("diverged", False)) for v in info.values()):
            return None  # PettingZoo: one info per agent
    for where, arr in _arrays(value):
        a = np.asarray(arr)
        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            return where or "value"
    return None


# Metrics that are legitimately undefined (null): no samples after the convergence time, a single
# vehicle, no MPC solve, never converged.
METRICS_OPTIONAL = {
    "convergence_time",
    "mpc_median_solve_us",
    "min_separation",
    "position_min",
    "position_max",
    "velocity_min",
    "velocity_max",
}


def _metrics_nulls(m: dict[str, Any], prefix: str = "metrics") -> str | None:
    """A null (NaN or inf in the core's JSON) where a metric must be a number."""
    for k, v in m.items():
        where = f"{prefix}.{k}"
        if k in METRICS_OPTIONAL:
            continue
        if v is None:
            return where + " is null (NaN/inf)"
        if isinstance(v, float) and not math.isfinite(v):
            return where
        if isinstance(v, dict):
            sub = _metrics_nulls(v, where)
            if sub:
                return sub
        if isinstance(v, list) and any(x is None for x in v):
            return where + " has null (NaN/inf)"
    return None


class NonFiniteError(AssertionError):
    """A statement's inner value is not finite (raised by ``check`` inside a statement)."""


def check_finite(value: Any) -> None:
    """For statements that hold several results: raise if any is not finite (see
    ``nonfinite_in``)."""
    if isinstance(value, list):
        for v in value:
            check_finite(v)
        return
    where = nonfinite_in(value)
    if where:
        raise NonFiniteError(f"non-finite {where}")


def _masked(value: dict[str, Any], ok: Any, name: str) -> str | None:
    import numpy as np

    n = ok.shape[0] if ok.ndim else 0
    for where, arr in _arrays(value):
        a = np.asarray(arr)
        if a.dtype.kind not in "fc":
            continue
        bad = ~np.isfinite(a[ok]) if a.ndim and a.shape[0] == n else ~np.isfinite(a)
        if np.any(bad):
            return f"{name}.{where}"
    return None


def probe_worlds(ns: dict[str, Any]) -> str | None:
    """Non-finite state in a running env of any World in the namespace."""
    import shoal

    for name, obj in list(ns.items()):
        if isinstance(obj, shoal.World):
            try:
                st = obj.state()
            except Exception:
                continue
            where = nonfinite_in(st)
            if where:
                return f"{name}.state(): non-finite {where} with status running"
    return None


def classify_exception(e: BaseException, clean: tuple[type[BaseException], ...]) -> str:
    name = type(e).__name__
    if name == "PanicException":
        return "BUG_PANIC"
    if isinstance(e, InvariantError):
        return "BUG_MISMATCH"
    if isinstance(e, NonFiniteError):
        return "BUG_NONFINITE"
    if isinstance(e, clean):
        return "CLEAN_ERROR" if str(e).strip() else "BUG_NO_MESSAGE"
    return "BUG_EXCEPTION"


def run_case(
    case: dict[str, Any], ns: dict[str, Any] | None = None, markers: bool = False
) -> dict[str, Any]:
    """Run one case in a fresh namespace and classify it. ``markers``: write each statement's
    index to stderr before running it (the parent names the statement that hung or crashed)."""
    ns = make_namespace() if ns is None else ns
    ns.update(case.get("vars", {}))
    clean = clean_types()
    outcome = "OK"
    result: dict[str, Any] = {"errors": [], "features": []}
    t0 = time.perf_counter()
    notes: list[str] = []
    diverged = False
    stmts = case["code"]
    for i, st in enumerate(stmts):
        src, kind = st["src"], st.get("kind", "setup")
        if any(n not in ns for n in st.get("needs", [])):
            continue
        if markers:
            print(f"--- stmt {i}", file=sys.stderr, flush=True)
        try:
            try:
                code = compile(src, f"<stmt {i}>", "eval")
                value = eval(code, ns)
            except SyntaxError:
                code = compile(src, f"<stmt {i}>", "exec")
                exec(code, ns)
                value = None
        except BaseException as e:
            if kind == "tamper":
                continue
            if isinstance(e, NameError | SyntaxError) or (
                isinstance(e, AttributeError) and "fuzz" in str(e)
            ):
                return _result(result, "INTERNAL", i, e, t0, f"fuzzer error: {e!r}")
            cls = classify_exception(e, clean)
            if cls == "CLEAN_ERROR":
                result["errors"].append(f"{type(e).__name__}: {normalize(str(e))}")
                if kind in ("setup", "check"):
                    return _result(result, "CLEAN_ERROR", i, e, t0, str(e))
                continue
            return _result(result, cls, i, e, t0, f"{type(e).__name__}: {e}")
        if kind in ("check", "hostile", "hostile_nan", "setup") and value is not None:
            try:
                where = nonfinite_in(value)
            except MemoryError:
                where = None
            if where:
                if kind == "hostile_nan":
                    notes.append(f"stmt {i}: non-finite {where} from non-finite input")
                else:
                    return _result(
                        result,
                        "BUG_NONFINITE",
                        i,
                        None,
                        t0,
                        f"non-finite {where} in the result of `{_short(src)}`",
                    )
            if _flags_divergence(value):
                diverged = True
        try:
            where = probe_worlds(ns)
        except MemoryError:
            where = None
        if where:
            return _result(result, "BUG_NONFINITE", i, None, t0, f"after `{_short(src)}`: {where}")
    if notes:
        outcome = "NOTE_NAN_PASSTHROUGH"
        result["reason"] = notes[0]
    elif diverged:
        outcome = "OK_DIVERGED"
    elif result["errors"]:
        outcome = "CLEAN_ERROR"
    return _result(result, outcome, len(stmts) - 1, None, t0, result.get("reason", ""))


def _flags_divergence(value: Any) -> bool:
    import numpy as np

    if isinstance(value, dict):
        if "status" in value and np.any(np.asarray(value["status"]) != 0):
            return True
        if "diverged" in value and np.any(value["diverged"]):
            return True
        if "state" in value and isinstance(value["state"], dict):
            return _flags_divergence(value["state"])
    if isinstance(value, tuple) and value and isinstance(value[-1], dict):
        return bool(np.any(value[-1].get("diverged", False)))
    return False


def _short(src: str) -> str:
    src = " ".join(src.split())
    return src if len(src) <= 100 else src[:97] + "..."


def _result(
    result: dict[str, Any],
    outcome: str,
    stmt: int,
    exc: BaseException | None,
    t0: float,
    reason: str,
) -> dict[str, Any]:
    result["outcome"] = outcome
    result["stmt"] = stmt
    result["secs"] = time.perf_counter() - t0
    result["reason"] = " ".join(str(reason).split())[:400]
    if exc is not None:
        result["exc"] = type(exc).__name__
        result["msg"] = str(exc)[:2000]
        if outcome.startswith("BUG") or outcome == "INTERNAL":
            tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
            result["traceback"] = "".join(tb)[-3000:]
    return result


# ----------------------------------------------------------------------------------------------


def serve(memory_mb: int) -> None:
    """The worker loop: one JSON case per stdin line, one JSON result per line back."""
    proto = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    os.dup2(2, 1)  # stray prints (and Rust's) go to stderr, never into the protocol
    sys.stdout = sys.stderr
    set_memory_limit(memory_mb)
    try:
        ns0 = make_namespace()
        del ns0
    except BaseException as e:
        proto.write(json.dumps({"ready": False, "error": repr(e)}) + "\n")
        return
    proto.write(json.dumps({"ready": True, "pid": os.getpid()}) + "\n")
    import warnings

    warnings.simplefilter("ignore")
    for line in sys.stdin:
        if not line.strip():
            continue
        case = json.loads(line)
        print(f"=== case {case.get('id')} run {case.get('run')}", file=sys.stderr, flush=True)
        try:
            res = run_case(case, markers=True)
        except BaseException as e:  # the classifier itself failed
            res = {"outcome": "INTERNAL", "reason": f"worker error: {e!r}", "stmt": -1}
        res["id"] = case.get("id")
        _clean_tmp()
        proto.write(json.dumps(res, default=str) + "\n")
        sys.stderr.flush()


def _clean_tmp() -> None:
    for name in os.listdir(tempfile.gettempdir()):
        if name.startswith(f"shoal-fuzz-{os.getpid()}-"):
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(tempfile.gettempdir(), name))


def main() -> None:
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--memory-mb", type=int, default=4096)
    p.add_argument("--replay", help="run one case file (JSON) here and print the outcome")
    args = p.parse_args()
    if args.replay:
        set_memory_limit(args.memory_mb)
        with open(args.replay, encoding="utf-8") as f:
            case = json.load(f)
        case = case.get("case", case)
        print(json.dumps(run_case(case), indent=2, default=str))
        return
    serve(args.memory_mb)


if __name__ == "__main__":
    main()
