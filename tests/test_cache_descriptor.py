"""The cache is walked by descriptors from ``/`` (issue 28, items 1, 12, 13, 14, 31a).

Item 1: a cache root whose parent another user owns, swapped for a symlink to that user's
tree (whose manifest vouches for a library with a constructor) while models load: the
constructor never runs, and the parent is refused in one line; a sticky root-owned
parent (like /tmp) is fine.  Item 12: a complete read-only cache is used and listed.
Item 31a: ``cache list`` creates nothing.  Item 13: a staging directory named after a
live but unrelated process is removed once old.  Item 14: a build racing ``cache clean``
rebuilds, or says in one line what happened.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from autobal import files
from autobal.structure import Structure
from autobal.runtime.engine import cache as artifact_cache
from autobal.runtime.engine.compiled import CompiledModel
from autobal.runtime.engine.errors import SettingError
from autobal.runtime.engine.loader import load_model

from test_cache_security import _evil_library, _tiny_point, _vouching_manifest

TINY = Structure(n_blades=3, n_modes=1, missing=(), n_balls=1, form="paper")
NOBODY = 65534
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="chown to another user needs root")
RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> None:
    """Swap two directory entries atomically (renameat2 RENAME_EXCHANGE): the path never goes missing."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.renameat2(-100, os.fsencode(a), -100, os.fsencode(b), RENAME_EXCHANGE) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))


def _quiet_load():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(TINY)


def _empty_generated(tmp_path, monkeypatch) -> Path:
    gen = tmp_path / "generated"
    gen.mkdir(exist_ok=True)
    monkeypatch.setattr(artifact_cache, "generated_root", lambda: gen)
    return gen


def _chown_tree(top: Path, uid: int) -> None:
    os.lchown(top, uid, uid)
    for dirpath, dirnames, filenames in os.walk(top):
        for n in dirnames + filenames:
            os.lchown(os.path.join(dirpath, n), uid, uid)


def _attack_setup(tmp_path, monkeypatch):
    """$XDG_CACHE_HOME/autobal holding TINY's genuine cache; beside it the attacker's copy whose library has a
    constructor and whose manifest vouches for it, and ``swap``, a symlink to it (all of the attacker's)."""
    monkeypatch.delenv("AUTOBAL_CACHE_DIR", raising=False)
    xdg = tmp_path / "xdg"
    xdg.mkdir()
    monkeypatch.setenv("XDG_CACHE_HOME", str(xdg))
    _empty_generated(tmp_path, monkeypatch)
    good = _quiet_load()
    ref = good.rhs(*_tiny_point(good))
    cache = xdg / "autobal"
    assert good.report.binary_dir.parent.parent == cache
    evil = xdg / "evil"
    shutil.copytree(cache, evil, symlinks=True)
    marker = tmp_path / "marker"
    evil_bin = evil / "bin" / good.report.binary_dir.name
    shutil.copyfile(_evil_library(tmp_path / "build-evil", marker), evil_bin / "libautobal_model.so")
    _vouching_manifest(evil_bin, good.report.binary_key)
    (xdg / "swap").symlink_to(evil, target_is_directory=True)
    _chown_tree(evil, NOBODY)
    os.lchown(xdg / "swap", NOBODY, NOBODY)
    return xdg, cache, marker, ref


class _Swapper(threading.Thread):
    """Exchange ``$XDG_CACHE_HOME/autobal`` with the symlink to the attacker's tree and back, every 0.7 ms."""

    def __init__(self, xdg: Path, on: float = 0.0007, off: float = 0.0007):
        super().__init__(daemon=True)
        self.xdg, self.on, self.off, self.stop, self.swaps = xdg, on, off, threading.Event(), 0

    def run(self):
        a, b = self.xdg / "autobal", self.xdg / "swap"
        while not self.stop.is_set():
            _exchange(a, b)
            time.sleep(self.on)
            _exchange(a, b)
            self.swaps += 1
            time.sleep(self.off)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.join()
        assert (self.xdg / "autobal").is_dir() and not (self.xdg / "autobal").is_symlink()


@needs_root
def test_swapped_cache_under_a_foreign_parent_never_loads_the_foreign_library(tmp_path, monkeypatch):
    """Item 1 as reproduced: the parent owned by another user (0755), the root swapped 0.7 ms on, 0.7 ms off."""
    xdg, cache, marker, ref = _attack_setup(tmp_path, monkeypatch)
    os.chown(xdg, NOBODY, NOBODY)
    os.chmod(xdg, 0o755)
    refused = 0
    with _Swapper(xdg) as swapper:
        for _ in range(250):
            with pytest.raises(SettingError) as e:
                _quiet_load()
            assert "owned by uid 65534" in str(e.value) and str(xdg) in str(e.value)
            refused += 1
        assert swapper.swaps > 10
    assert refused == 250 and not marker.exists(), "the planted library's constructor ran"
    # the command line: one line, exit 2, the parent named
    env = {k: v for k, v in os.environ.items() if k != "AUTOBAL_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(xdg)
    proc = subprocess.run([sys.executable, "-m", "autobal.runtime.cli", "equilibrium", "--rpm", "15000", "--json"],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == "" and len(proc.stderr.strip().splitlines()) == 1 and "uid 65534" in proc.stderr
    assert not marker.exists()


@needs_root
def test_descriptor_walk_alone_defeats_the_swap(tmp_path, monkeypatch):
    """Even with the parent check out of the way, every load reads one verified tree: the genuine one, or
    it refuses (the swapped-in symlink and tree are another user's); 250 loads, the marker never appears."""
    xdg, cache, marker, ref = _attack_setup(tmp_path, monkeypatch)
    os.chown(xdg, NOBODY, NOBODY)
    real = files.path_problem
    monkeypatch.setattr(files, "path_problem", lambda st: None if st.st_uid == NOBODY else real(st))
    loaded = refused = 0
    with _Swapper(xdg, off=0.01):  # off longer, so that some loads see only the genuine tree
        for _ in range(250):
            try:
                m = _quiet_load()
            except SettingError as e:
                assert "65534" in str(e)
                refused += 1
            else:
                np.testing.assert_allclose(m.rhs(*_tiny_point(m)), ref, rtol=1e-14)
                assert m.report.binary_reused and m.report.sources_reused  # nothing was removed or rebuilt
                loaded += 1
    assert not marker.exists(), "the planted library's constructor ran"
    assert loaded + refused == 250 and loaded > 0
    assert (cache / "bin").is_dir() and not os.path.islink(cache)


def test_parents_writable_by_others_are_refused_and_a_sticky_root_owned_one_is_not(tmp_path, monkeypatch):
    _empty_generated(tmp_path, monkeypatch)
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)  # no sticky bit: anyone may rename the cache away
    monkeypatch.setenv("AUTOBAL_CACHE_DIR", str(shared / "deeper" / "cache"))
    with pytest.raises(SettingError, match=r"writable by others \(mode 0777\).*fix"):
        artifact_cache.secure_root()
    assert not (shared / "deeper").exists()  # refused before anything is made below it
    if os.geteuid() == 0:
        sticky = tmp_path / "sticky"
        sticky.mkdir()
        os.chmod(sticky, 0o1777)  # like /tmp: root's, sticky
        monkeypatch.setenv("AUTOBAL_CACHE_DIR", str(sticky / "cache"))
        m = _quiet_load()
        assert m.report.binary_dir.parent.parent == sticky / "cache"
        assert m.rhs(*_tiny_point(m)).shape == (m.n_state,)
        # and through a symlink of ours in it (a link of another user's there is refused)
        (sticky / "link").symlink_to(sticky / "cache", target_is_directory=True)
        monkeypatch.setenv("AUTOBAL_CACHE_DIR", str(sticky / "link"))
        assert _quiet_load().report.binary_reused
        os.lchown(sticky / "link", NOBODY, NOBODY)
        with pytest.raises(SettingError, match="symlink owned by uid 65534"):
            _quiet_load()


def test_cache_list_creates_no_cache(tmp_path):
    missing = tmp_path / "not-yet" / "cache"
    env = dict(os.environ, AUTOBAL_CACHE_DIR=str(missing))
    for action in ("list", "clean"):
        proc = subprocess.run([sys.executable, "-m", "autobal.runtime.cli", "cache", action, "--json"],
                              capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr
        payload = json.loads(proc.stdout)
        assert payload["root"] == str(missing) and payload.get("entries", []) == [] and payload.get("removed", 0) == 0
    assert not (tmp_path / "not-yet").exists()


def _mount_read_only(path: Path) -> bool:
    """Bind-mount ``path`` read-only onto itself (root with CAP_SYS_ADMIN), else False."""
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    if subprocess.run(["mount", "--bind", str(path), str(path)], capture_output=True).returncode != 0:
        return False
    if subprocess.run(["mount", "-o", "remount,bind,ro", str(path), str(path)], capture_output=True).returncode != 0:
        subprocess.run(["umount", str(path)], capture_output=True)
        return False
    return True


def test_read_only_cache_is_used_and_listed(tmp_path, monkeypatch):
    """A complete cache on a read-only file system loads and lists in a fresh process, writing nothing."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("AUTOBAL_CACHE_DIR", str(cache))
    gen = _empty_generated(tmp_path, monkeypatch)
    ref = _quiet_load()
    if not _mount_read_only(cache):
        pytest.skip("a read-only bind mount needs root with CAP_SYS_ADMIN")
    try:
        with pytest.raises(OSError):
            (cache / "probe").touch()  # it is read-only, even for root
        before = sorted(str(p) for p in cache.rglob("*"))
        script = (
            "import sys, warnings\nfrom pathlib import Path\n"
            "from autobal.structure import Structure\nfrom autobal.runtime.engine import cache\n"
            f"cache.generated_root = lambda: Path({str(gen)!r})\n"
            "from autobal.runtime.engine.loader import load_model\n"
            "with warnings.catch_warnings(record=True) as caught:\n"
            "    warnings.simplefilter('always', cache.ArtifactWarning)\n"
            "    m = load_model(Structure(n_blades=3, n_modes=1, missing=(), n_balls=1, form='paper'))\n"
            "print(m.report.sources_reused, m.report.binary_reused, m.library is not None,\n"
            "      [str(w.message) for w in caught if w.category is cache.ArtifactWarning])\n")
        env = dict(os.environ, AUTOBAL_CACHE_DIR=str(cache))
        proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == "True True True []"
        proc = subprocess.run([sys.executable, "-m", "autobal.runtime.cli", "cache", "list", "--json"],
                              capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr
        listed = json.loads(proc.stdout)["entries"]
        assert {e["path"] for e in listed} == {str(ref.report.source_dir), str(ref.report.binary_dir)}
        assert sorted(str(p) for p in cache.rglob("*")) == before
    finally:
        subprocess.run(["umount", str(cache)], capture_output=True)


def test_staging_named_after_a_live_unrelated_process_is_removed_once_old(tmp_path):
    parent = tmp_path / "cache" / "bin"
    parent.mkdir(parents=True)
    live = os.getppid()  # alive, and building nothing
    no_lock = parent / f".slug-key{files.STAGE_MARK}{live}-aaaa"
    free_lock = parent / f".slug-key{files.STAGE_MARK}{live}-bbbb"
    held = parent / f".slug-key{files.STAGE_MARK}{live}-cccc"
    for d in (no_lock, free_lock, held):
        d.mkdir()
    (free_lock / files.LOCK_NAME).touch()
    fd = os.open(held / files.LOCK_NAME, os.O_CREAT | os.O_WRONLY, 0o600)
    import fcntl

    fcntl.flock(fd, fcntl.LOCK_EX)  # a build in progress
    try:
        assert files.remove_stale_staging(parent) == []  # young: may be a build being set up
        old = time.time() - 2 * files.STAGE_GRACE
        for d in (no_lock, free_lock, held):
            os.utime(d, (old, old))
        assert sorted(files.remove_stale_staging(parent)) == sorted([no_lock, free_lock])
        assert held.is_dir()
    finally:
        os.close(fd)
    # `cache clean` removes such a directory and does not call it in use
    cache = tmp_path / "cache"
    os.chmod(cache, 0o700)
    orphan = parent / f".slug-key{files.STAGE_MARK}1-dddd"  # pid 1: always alive
    orphan.mkdir()
    os.utime(orphan, (old, old))
    proc = subprocess.run([sys.executable, "-m", "autobal.runtime.cli", "cache", "clean", "--json"],
                          capture_output=True, text=True, env=dict(os.environ, AUTOBAL_CACHE_DIR=str(cache)))
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    assert payload["kept_in_use"] == 0 and payload["removed"] >= 2 and not orphan.exists() and not held.exists()


def test_build_racing_cache_clean_rebuilds_or_says_so(tmp_path, monkeypatch):
    """A thread cleans the cache in a loop (as `autobal cache clean` does) while the library is built
    and loaded: each load succeeds, or fails with the one line that names the concurrent clean."""
    import argparse
    import contextlib
    import io

    from autobal.runtime.cli.main import cmd_cache

    monkeypatch.setenv("AUTOBAL_CACHE_DIR", str(tmp_path / "cache"))
    gen = _empty_generated(tmp_path, monkeypatch)
    first = _quiet_load()
    shutil.copytree(first.report.source_dir, gen / TINY.slug())  # the sources stay; the library is cleaned away
    ref = first.rhs(*_tiny_point(first))
    stop = threading.Event()
    cleans = []

    def clean_loop():
        while not stop.is_set():
            with contextlib.redirect_stdout(io.StringIO()):
                cmd_cache(argparse.Namespace(action="clean", json=True))
            cleans.append(1)
            time.sleep(0.02)

    cleaner = threading.Thread(target=clean_loop, daemon=True)
    outcomes = []
    cleaner.start()
    try:
        for _ in range(6):
            try:
                m = _quiet_load()
            except CompiledModel.Corrupt as e:
                assert "kept vanishing" in str(e) and "cache clean" in str(e), str(e)
                outcomes.append("said so")
            else:
                np.testing.assert_allclose(m.rhs(*_tiny_point(m)), ref, rtol=1e-14)
                outcomes.append("loaded")
    finally:
        stop.set()
        cleaner.join()
    assert len(cleans) > 10 and len(outcomes) == 6


def test_library_removed_right_after_it_was_built_is_built_again(tmp_path, monkeypatch):
    """Item 14, deterministically: a clean that removes the library between its publication and its check."""
    from autobal.runtime.engine import build as build_module

    monkeypatch.setenv("AUTOBAL_CACHE_DIR", str(tmp_path / "cache"))
    _empty_generated(tmp_path, monkeypatch)
    real, calls = build_module.build, []

    def build_then_cleaned(*a, **k):
        out = real(*a, **k)
        calls.append(out)
        if len(calls) == 1:
            shutil.rmtree(out)  # as `autobal cache clean` would, at the worst moment
        return out

    monkeypatch.setattr(build_module, "build", build_then_cleaned)
    m = _quiet_load()
    assert len(calls) == 2 and m.report.binary_dir == calls[1] and m.rhs(*_tiny_point(m)).shape == (m.n_state,)
