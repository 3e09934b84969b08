"""Hostile dataset folders: ``load`` (and the Minari view's loader, and ``bc``) read only the
files a writer names, inside the folder, not through links, each against its SHA-256, and a
corrupt or non-finite episode is one error naming it."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from shoal_agents.dataset import generate, load

_SCRIPT = Path(sys.executable).with_name("shoal-agents")
CLI = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "shoal_agents.cli"]


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "good"
    generate("adaptive_smc", 2, 0, out, workers=1)
    return out


def _variant(good: Path, tmp_path: Path, name: str = "bad") -> tuple[Path, dict]:
    path = tmp_path / name
    shutil.copytree(good, path, symlinks=True)
    return path, json.loads((path / "multiagent" / "manifest.json").read_text())


def _write_manifest(path: Path, manifest: object) -> None:
    (path / "multiagent" / "manifest.json").write_text(json.dumps(manifest))


def _reseal(path: Path, manifest: dict, name: str) -> None:
    """The manifest made to match the (edited) file ``name``: a tamperer who rewrote both."""
    f = path / "multiagent" / name
    manifest["files"][name] = f.stat().st_size
    manifest["sha256"][name] = hashlib.sha256(f.read_bytes()).hexdigest()
    _write_manifest(path, manifest)


def _one_line(r: subprocess.CompletedProcess[str]) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "unexpected" not in lines[0], r.stderr
    return lines[0]


@pytest.mark.parametrize("name", ["../../etc/passwd", "/etc/passwd", "episode_x/../../x.npz",
                                  "episode_0000.npz/../../good/multiagent/metadata.json",
                                  "manifest.json", "episode_00.npz", 7])  # fmt: skip
def test_names_outside_the_writers_pattern_are_refused(good, tmp_path, name) -> None:
    path, manifest = _variant(good, tmp_path)
    manifest["files"][name] = 1024
    manifest["sha256"][name] = "0" * 64
    manifest["episodes"] += 1
    _write_manifest(path, manifest)
    with pytest.raises(ValueError, match=r"not a file of a shoal\.multiagent/1 dataset"):
        load(path)


def test_a_symlink_is_refused_even_to_an_identical_file(good, tmp_path) -> None:
    path, _ = _variant(good, tmp_path)
    ep = path / "multiagent" / "episode_0001.npz"
    outside = tmp_path / "outside.npz"
    shutil.copy(ep, outside)
    ep.unlink()
    ep.symlink_to(outside)
    with pytest.raises(ValueError, match=r"episode_0001\.npz is a symbolic link"):
        load(path)


def test_a_file_without_a_sha256_is_refused(good, tmp_path) -> None:
    path, manifest = _variant(good, tmp_path)
    del manifest["sha256"]["episode_0000.npz"]
    _write_manifest(path, manifest)
    with pytest.raises(ValueError, match=r"episode_0000\.npz has no SHA-256"):
        load(path)


@pytest.mark.parametrize("manifest", [[1, 2], "x", 3, None])
def test_a_manifest_that_is_not_an_object_is_a_clear_error(good, tmp_path, manifest) -> None:
    path, _ = _variant(good, tmp_path)
    _write_manifest(path, manifest)
    with pytest.raises(ValueError, match="not an object"):
        load(path)


@pytest.mark.parametrize("damage", ["garbage", "truncated_zip"])
def test_a_corrupt_episode_is_one_error_naming_it(good, tmp_path, damage) -> None:
    path, manifest = _variant(good, tmp_path)
    ep = path / "multiagent" / "episode_0001.npz"
    blob = ep.read_bytes()
    ep.write_bytes(b"\0" * len(blob) if damage == "garbage" else blob[: len(blob) // 2])
    _reseal(path, manifest, ep.name)
    with pytest.raises(ValueError, match=r"episode_0001\.npz is corrupt"):
        load(path)
    r = subprocess.run([*CLI, "bc", "--dataset", str(path), "--out", str(tmp_path / "m.pt")],
                       capture_output=True, text=True, timeout=180)  # fmt: skip
    assert "episode_0001.npz is corrupt" in _one_line(r)


def test_bc_refuses_non_finite_data_and_saves_nothing(good, tmp_path) -> None:
    path, manifest = _variant(good, tmp_path)
    ep = path / "multiagent" / "episode_0001.npz"
    with np.load(ep) as z:
        arrays = dict(z)
    arrays["observations"][3, 0, 2] = np.nan
    with open(ep, "wb") as f:
        np.savez_compressed(f, **arrays)
    _reseal(path, manifest, ep.name)
    out = tmp_path / "m.pt"
    r = subprocess.run([*CLI, "bc", "--dataset", str(path), "--out", str(out),
                        "--view", "multiagent"], capture_output=True, text=True,
                       timeout=180)  # fmt: skip
    line = _one_line(r)
    assert "episode 1 (seed 1)" in line and "non-finite observations" in line
    assert not out.exists()


def test_the_minari_view_is_not_read_through_a_link(good, tmp_path) -> None:
    pytest.importorskip("minari")
    from shoal_agents.dataset import load_minari

    assert len(load_minari(good)[1]) == 2
    path, _ = _variant(good, tmp_path)
    data = next((path / "minari").glob("*/*/data"))
    real = tmp_path / "elsewhere"
    shutil.move(data, real)
    data.symlink_to(real, target_is_directory=True)
    with pytest.raises(ValueError, match="symbolic link"):
        load_minari(path)


# ---- work submitted lazily, nothing left by a bad scenario -------------------------------------


def test_episodes_are_submitted_lazily(tmp_path, monkeypatch) -> None:
    from concurrent.futures import ProcessPoolExecutor

    from shoal_agents.dataset import local

    in_flight: list[int] = []

    class Counting(ProcessPoolExecutor):
        def submit(self, *args, **kwargs):  # type: ignore[no-untyped-def, override]
            future = super().submit(*args, **kwargs)
            in_flight.append(sum(1 for f in self._pending_work_items.values()
                                 if not f.future.done()))  # fmt: skip
            return future

    monkeypatch.setattr(local, "ProcessPoolExecutor", Counting)
    generate("pid", 7, 0, tmp_path / "lazy", workers=1)
    assert len(in_flight) == 7 and max(in_flight) <= 2  # the window: 2 × workers
    assert len(load(tmp_path / "lazy")[1]) == 7


def test_too_many_episodes_is_refused_before_anything_is_built(tmp_path) -> None:
    from shoal_agents.dataset import MAX_EPISODES, generate_ray

    for gen in (generate, generate_ray):
        with pytest.raises(ValueError, match=str(MAX_EPISODES)):
            gen("pid", MAX_EPISODES + 1, 0, tmp_path / "a" / "b")
        with pytest.raises(ValueError, match="episodes"):
            gen("pid", 10**18, 0, tmp_path / "a" / "b")
    assert list(tmp_path.iterdir()) == []


def test_a_bad_scenario_creates_no_folder(tmp_path) -> None:
    r = subprocess.run([*CLI, "dataset", "--controller", "pid", "--episodes", "1", "--scenario",
                        "nope", "--out", str(tmp_path / "a" / "b" / "out")],
                       capture_output=True, text=True, timeout=180)  # fmt: skip
    assert "unknown scenario" in _one_line(r)
    assert list(tmp_path.iterdir()) == []
