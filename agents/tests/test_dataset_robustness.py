"""`shoal-agents dataset` under signals and I/O errors: the real CLI in subprocesses, real files.

Processes of a run are found by a unique environment variable (inherited by the spawned workers
and multiprocessing's resource tracker) in /proc/<pid>/environ; zombies have an empty environ.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType

import numpy as np
import pytest
from shoal_agents.dataset import Interrupted, generate, load
from shoal_agents.dataset.signals import checkpoint, interruptible, signals_interrupt

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="scans /proc, POSIX signals")

_SCRIPT = Path(sys.executable).with_name("shoal-agents")
CLI = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "shoal_agents.cli"]
MARKER = "SHOAL_DATASET_TEST_MARKER"
MANY = "400"  # episodes: far more than a test waits for (≈ 0.15 s each)


def _marked(marker: str) -> list[int]:
    """Live processes carrying ``MARKER=marker`` in their environment."""
    needle = f"{MARKER}={marker}".encode()
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                env = (d / "environ").read_bytes()
            except OSError:
                continue
            if needle in env.split(b"\0"):
                pids.append(int(d.name))
    return pids


def _wait_for(predicate: Callable[[], object], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def _partials(out: Path) -> list[Path]:
    return sorted(out.parent.glob(f".{out.name}.partial-*"))


@pytest.fixture
def marker() -> Iterator[str]:
    token = uuid.uuid4().hex
    yield token
    for pid in _marked(token):  # only processes this test started, should one be left
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _start(out: Path, marker: str, episodes: str = MANY) -> subprocess.Popen[str]:
    env = {**os.environ, MARKER: marker}
    args = ["dataset", "--controller", "pid", "--episodes", episodes, "--out", str(out)]
    return subprocess.Popen([*CLI, *args], env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip


def _run(out: Path, episodes: str = "1", **kwargs: object) -> subprocess.CompletedProcess[str]:
    args = ["dataset", "--controller", "pid", "--episodes", episodes, "--out", str(out)]
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=180,
                          stdin=subprocess.DEVNULL, **kwargs)  # type: ignore[call-overload]  # fmt: skip


def _first_episode_written(out: Path) -> bool:
    return any((p / "multiagent" / "episode_0000.npz").exists() for p in _partials(out))


@pytest.mark.parametrize(
    ("sig", "when", "group"),
    [
        (signal.SIGTERM, "mid", False),  # `kill <pid>`, episodes being written
        (signal.SIGTERM, "early", False),  # while the workers are still starting
        (signal.SIGINT, "mid", False),
        (signal.SIGINT, "mid", True),  # Ctrl-C: the whole process group, workers included
        (signal.SIGINT, "early", True),  # Ctrl-C while the workers are still importing
    ],
)
def test_a_signal_mid_run_leaves_no_folder_no_worker_and_one_line(
    tmp_path, marker, sig, when, group
) -> None:
    out = tmp_path / "ds"
    proc = _start(out, marker)
    if when == "early":
        _wait_for(lambda: _partials(out), 20, "the partial folder")
    else:
        _wait_for(lambda: _first_episode_written(out), 20, "the first episode")
        assert len(_marked(marker)) >= 2, "the parent and at least one worker"
    if group:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig
    assert stdout == ""
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"shoal-agents: interrupted by {signal.Signals(sig).name}")
    assert list(tmp_path.iterdir()) == []  # neither the dataset nor its partial folder
    _wait_for(lambda: not _marked(marker), 5, "the workers to exit")


def test_a_signal_is_raised_at_a_wait_or_a_checkpoint_never_where_it_lands() -> None:
    with signals_interrupt():
        signal.raise_signal(signal.SIGTERM)  # the handler has run when this returns
        landed = True  # not raised here: this could be the middle of a zipfile write
        with pytest.raises(Interrupted) as caught:
            checkpoint()
        assert landed and caught.value.signum == signal.SIGTERM
        checkpoint()  # raised once: the cleanup that follows is not interrupted
        signal.raise_signal(signal.SIGINT)  # later signals are only recorded
        checkpoint()
    with signals_interrupt():  # a fresh block; a wait is interrupted at once
        timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()
        t0 = time.monotonic()
        with pytest.raises(Interrupted) as caught, interruptible():
            threading.Event().wait(30)
        timer.join()
        assert caught.value.signum == signal.SIGINT and time.monotonic() - t0 < 10
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handlers are restored


def test_a_signal_inside_a_zipfile_write_is_an_interrupt_not_a_value_error() -> None:
    # Raised from the handler, a signal inside zipfile's member writer (np.savez_compressed of
    # an episode) left the archive's write handle open, and its close raised "ValueError: Can't
    # close the ZIP file ..." in place of the interrupt (a CI run's SIGTERM, exit status 2).
    def deliver_inside_the_writer(frame: FrameType, event: str, arg: object) -> None:
        if event == "call" and frame.f_code.co_qualname == "_ZipWriteFile.__init__":
            sys.setprofile(None)
            signal.raise_signal(signal.SIGTERM)

    with signals_interrupt():
        buf = io.BytesIO()
        sys.setprofile(deliver_inside_the_writer)
        try:
            np.savez_compressed(buf, a=np.zeros(3), b=np.ones(3))
        finally:
            sys.setprofile(None)
        with np.load(io.BytesIO(buf.getvalue())) as written:  # the write finished whole
            assert sorted(written.files) == ["a", "b"]
        with pytest.raises(Interrupted) as caught:
            checkpoint()
        assert caught.value.signum == signal.SIGTERM


def test_sigkill_of_the_parent_takes_the_workers_and_the_next_run_cleans_up(
    tmp_path, marker
) -> None:
    out = tmp_path / "ds"
    proc = _start(out, marker)
    _wait_for(lambda: _first_episode_written(out), 20, "the first episode")
    workers = [p for p in _marked(marker) if p != proc.pid]
    assert workers, "spawned workers (and the resource tracker) are running"
    proc.kill()
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    # Workers blocked in an episode notice the parent's death on their own.
    _wait_for(lambda: not _marked(marker), 5, "the orphaned workers to exit")
    # What SIGKILL leaves behind never loads, neither the folder nor its multiagent/.
    [partial] = _partials(out)
    assert partial.name.startswith(f".ds.partial-{proc.pid}-")
    assert (partial / "multiagent" / "episode_0000.npz").exists()
    for path in (partial, partial / "multiagent"):
        with pytest.raises(ValueError, match="partial folder"):
            load(path)
    assert not out.exists()
    # The next run for the same target removes it, says so, and writes a complete dataset.
    r = _run(out)
    assert r.returncode == 0, r.stderr
    assert f"removed {partial}, left by a killed run" in r.stderr
    assert _partials(out) == []
    meta, eps = load(out)
    assert meta["seeds"] == [0]
    assert len(eps) == 1


def test_a_worker_killed_mid_run_is_one_line_and_nothing_written(tmp_path, marker) -> None:
    out = tmp_path / "ds"
    proc = _start(out, marker)
    _wait_for(lambda: _first_episode_written(out), 20, "the first episode")
    workers = []
    for pid in _marked(marker):
        with contextlib.suppress(OSError):
            ppid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid == proc.pid and b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                workers.append(pid)
    assert workers
    os.kill(workers[0], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert stdout == ""
    assert stderr.strip().splitlines() == [
        f"shoal-agents: an episode worker died unexpectedly; nothing written to {out}"
    ]
    assert list(tmp_path.iterdir()) == []
    _wait_for(lambda: not _marked(marker), 5, "the other workers to exit")


def test_the_partial_folder_of_a_live_run_is_left_alone(tmp_path) -> None:
    out = tmp_path / "ds"
    live = tmp_path / f".ds.partial-{os.getpid()}-live"  # this pytest process: running
    (live / "multiagent").mkdir(parents=True)
    r = _run(out)
    assert r.returncode == 0, r.stderr
    assert live.is_dir()
    assert f"left {live}: its run (pid {os.getpid()}) is still going" in r.stderr
    assert len(load(out)[1]) == 1


def test_load_refuses_every_incomplete_folder(tmp_path) -> None:
    good = tmp_path / "good"
    generate("pid", 2, 0, good, workers=1)
    meta, eps = load(good)
    assert len(eps) == 2
    assert load(good / "multiagent")[0] == meta
    assert (good / "multiagent" / "manifest.json").is_file()

    def variant(name: str) -> Path:
        path = tmp_path / name
        shutil.copytree(good, path)
        return path

    no_manifest = variant("no_manifest")
    (no_manifest / "multiagent" / "manifest.json").unlink()
    truncated = variant("truncated")
    ep = truncated / "multiagent" / "episode_0001.npz"
    ep.write_bytes(ep.read_bytes()[:1000])
    missing = variant("missing")
    (missing / "multiagent" / "episode_0000.npz").unlink()
    partial = variant(".good.partial-1-abcdefgh")  # complete files, but a partial's name
    (tmp_path / "empty").mkdir()
    cases = {
        no_manifest: "no manifest.json",
        truncated: "episode_0001.npz is missing or truncated",
        missing: "episode_0000.npz is missing or truncated",
        partial: "partial folder",
        tmp_path / "empty": "no manifest.json",
        tmp_path / "absent": "not a dataset folder",
    }
    for path, why in cases.items():
        with pytest.raises(ValueError, match=why) as info:
            load(path)
        assert path.name in str(info.value)
    with pytest.raises(ValueError, match="partial folder"):
        load(partial / "multiagent")
    # The CLI's consumers report it in one line too.
    bc = subprocess.run([*CLI, "bc", "--dataset", str(no_manifest), "--out", str(tmp_path / "m")],
                        capture_output=True, text=True, timeout=180)  # fmt: skip
    assert bc.returncode == 2
    assert bc.stderr.strip().splitlines() == [bc.stderr.strip()]
    assert "no manifest.json" in bc.stderr


def _assert_one_line_io_error(r: subprocess.CompletedProcess[str], out: Path, reason: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stdout == ""
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    # The CLI checks --out before anything loads (its own wording), else the writer reports.
    early = lines[0].startswith(f"shoal-agents: --out {out}")
    assert early or lines[0].startswith(f"shoal-agents: cannot write dataset {out}: "), lines
    said = ("not a folder" in lines[0] or "cannot write in" in lines[0]) if early else False
    assert reason in lines[0] or said, lines


def test_a_parent_that_is_a_file(tmp_path) -> None:
    (tmp_path / "file").write_text("not a folder\n")
    for out in (tmp_path / "file" / "ds", tmp_path / "file" / "deeper" / "ds"):
        r = _run(out)
        _assert_one_line_io_error(r, out, f"{tmp_path / 'file'} is not a directory")
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_a_target_that_cannot_be_written(tmp_path) -> None:
    if os.geteuid() != 0:
        parent = tmp_path / "read_only"
        parent.mkdir()
        parent.chmod(0o500)
        reason = os.strerror(errno.EACCES)
    else:  # root ignores permission bits: sysfs refuses new directories even to root
        parent = Path("/sys")
        reason = os.strerror(errno.EPERM)
    probe = parent / f"probe-{uuid.uuid4().hex}"
    try:
        probe.mkdir()
    except OSError:
        pass
    else:
        probe.rmdir()
        pytest.skip(f"{parent} is writable here")
    out = parent / f"ds-{uuid.uuid4().hex}"
    try:
        r = _run(out)
        _assert_one_line_io_error(r, out, reason)
        assert not out.exists()
        assert not _partials(out)
    finally:
        if parent != Path("/sys"):
            parent.chmod(0o700)


def test_a_full_disk_mid_write(tmp_path) -> None:
    """A 64 KiB file-size limit (RLIMIT_FSIZE; Python ignores SIGXFSZ, so writes past it fail
    with EFBIG, even for root): the first episode file does not fit."""
    import resource

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))

    out = tmp_path / "ds"
    r = _run(out, episodes="2", preexec_fn=limit)
    _assert_one_line_io_error(r, out, f"{os.strerror(errno.EFBIG)} (writing multiagent/episode_")
    assert list(tmp_path.iterdir()) == []


def test_no_space_left_on_device(tmp_path) -> None:
    """A real ENOSPC: a 256 KiB tmpfs in a private mount namespace (gone with the process)."""
    unshare = shutil.which("unshare")
    if unshare is None:
        pytest.skip("no unshare")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    out = mnt / "ds"
    cli = " ".join(f"'{a}'" for a in [*CLI, "dataset", "--controller", "pid", "--episodes", "2",
                                      "--out", str(out)])  # fmt: skip
    mount = f"mount -t tmpfs -o size=256k tmpfs '{mnt}' || exit 99"
    script = f"{mount}; {cli}; rc=$?; ls -A '{mnt}'; exit $rc"
    r = subprocess.run([unshare, "--mount", "sh", "-c", script], capture_output=True, text=True,
                       timeout=180, stdin=subprocess.DEVNULL)  # fmt: skip
    if r.returncode == 99 or "unshare failed" in r.stderr or "unshare:" in r.stderr:
        pytest.skip(f"cannot mount a private tmpfs here: {r.stderr.strip()}")
    assert r.stdout == ""  # `ls -A` of the full tmpfs: nothing left behind
    _assert_one_line_io_error(r, out, os.strerror(errno.ENOSPC))
    assert list(mnt.iterdir()) == []
