"""The cache: find and check a model's artifacts; regenerate or rebuild them when they
are missing, stale or corrupt (``loader.load_model`` then opens them).

Where artifacts come from, in order:
1. ``generated/<slug>/`` (committed sources of the default models), if its manifest's
   source key is the expected one and every file's checksum matches;
2. ``<cache>/src/<slug>-<key>/``, the same check;
3. otherwise the model is derived and emitted (this is the only path that imports
   sympy) and written to the cache.

The compiled library lives in ``<cache>/bin/<slug>-<binary key>/`` and is checked the
same way.  Without a C compiler the serialized CasADi functions run in CasADi's virtual
machine instead, with one warning.  Nothing is loaded except through a manifest from
one of these directories; ``.casadi`` files are CasADi's own text serialization (no
pickle).  The cache root is ``$AUTOBAL_CACHE_DIR``, else ``$XDG_CACHE_HOME/autobal``,
else ``~/.cache/autobal``.

Trust (a manifest vouches only for its own directory, so the directory must be the
user's): the cache root and its ``src/`` and ``bin/`` must be directories owned by the
user and writable by no one else, otherwise ``SettingError`` (exit 2, naming the path and
the fix).  No symlink inside the cache is followed: an artifact directory or file that is
a symlink is rejected and replaced.  Every file is read through a descriptor opened with
``O_NOFOLLOW`` and checked against its manifest at the moment it is used
(``read_artifact``); the library is loaded from a private copy of exactly the verified
bytes (``private_library``), by ctypes and by CasADi's ``external`` alike.  Staging
directories of killed builds are removed once no live process holds their lock.
"""

from __future__ import annotations

import atexit
import errno
import json
import os
import shutil
import stat
import sys
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from ... import files as fileio
from ... import keys
from ...artifacts import BINARY_KIND, C_SOURCE, CC, CFLAGS, LIBRARY, MANIFEST, SOURCES_KIND, binary_dir_name, source_dir_name
from ...structure import Structure
from .errors import EnvironmentFailure, SettingError


class ArtifactWarning(UserWarning):
    """An artifact was stale, corrupt or could not be compiled (the run goes on)."""


MANIFEST_LIMIT = 1 << 20  # a manifest is a few kB
_ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EIO}


class ArtifactCorrupt(RuntimeError):
    """A file did not match its manifest when it was read for use."""


def cache_root() -> Path:
    """``$AUTOBAL_CACHE_DIR``, else ``$XDG_CACHE_HOME/autobal`` (an absolute one), else ``~/.cache/autobal``."""
    env = os.environ.get("AUTOBAL_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "autobal"


def os_failure(path: Path, e: OSError, doing: str = "cannot use the cache directory"):
    """The one-line error of an ``OSError`` on the cache: exit 4 for the machine, 2 for a setting."""
    text = f"{doing} {path}: {e.strerror or e}"
    if e.errno in _ENVIRONMENT_ERRNOS:
        return EnvironmentFailure(text)
    return SettingError(f"{text}; fix: make it a writable directory of yours, or set AUTOBAL_CACHE_DIR to one")


def check_private(path: Path, what: str, st: os.stat_result | None = None) -> None:
    """``SettingError`` unless ``path`` is a directory owned by this user that no one else can write."""
    if st is None:
        try:
            st = os.lstat(path)
        except OSError as e:
            raise os_failure(path, e) from None
    if stat.S_ISLNK(st.st_mode):
        raise SettingError(f"{what} {path} is a symlink; fix: remove it (autobal never follows links in its cache)")
    if not stat.S_ISDIR(st.st_mode):
        raise SettingError(f"{what} {path} is not a directory; fix: set AUTOBAL_CACHE_DIR to a directory")
    if st.st_uid != os.geteuid():
        raise SettingError(f"{what} {path} is owned by uid {st.st_uid}, not by you (uid {os.geteuid()}), so another "
                           "user could plant code in it; fix: set AUTOBAL_CACHE_DIR to a directory of your own")
    if st.st_mode & 0o022:
        raise SettingError(f"{what} {path} is writable by others (mode {stat.S_IMODE(st.st_mode):04o}), so they could "
                           f"plant code in it; fix: chmod go-w {path}")


def secure_root() -> Path:
    """The cache root, created 0700 if missing, checked with ``check_private`` (it may itself be a link)."""
    root = cache_root()
    try:
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
    except (FileExistsError, NotADirectoryError):
        raise SettingError(f"cache directory {root} is not a directory; fix: set AUTOBAL_CACHE_DIR to a directory") from None
    except OSError as e:
        raise os_failure(root, e) from None
    try:
        st = os.stat(root)
    except OSError as e:
        raise os_failure(root, e) from None
    check_private(root, "cache directory", st)
    if not os.access(root, os.W_OK | os.X_OK):
        raise SettingError(f"cache directory {root} is not writable; fix: chmod u+rwx {root}, or set "
                           "AUTOBAL_CACHE_DIR to a writable directory")
    return root


def cache_dir(sub: str) -> Path:
    """``<cache>/<sub>`` (src or bin), checked like the root; stale staging directories removed."""
    d = secure_root() / sub
    try:
        if os.path.islink(d):
            os.unlink(d)
        d.mkdir(exist_ok=True, mode=0o700)
    except OSError as e:
        raise os_failure(d, e) from None
    check_private(d, "cache directory")
    fileio.remove_stale_staging(d)
    return d


def generated_root() -> Path:
    from ... import generated

    return Path(generated.__file__).resolve().parent


@dataclass
class LoadReport:
    """Where the artifacts came from and what had to be done."""

    source_dir: Path | None = None
    binary_dir: Path | None = None
    source_key: str = ""
    binary_key: str | None = None
    sources_reused: bool = False
    binary_reused: bool = False
    backend: str = "compiled"  # or "casadi-vm"
    notes: list[str] = field(default_factory=list)


def _open_dir(directory: Path) -> int:
    return os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)


def _manifest(dfd: int) -> dict:
    try:
        manifest = json.loads(fileio.read_regular(MANIFEST, dir_fd=dfd, limit=MANIFEST_LIMIT))
    except FileNotFoundError:
        raise ArtifactCorrupt("no manifest") from None
    except OSError as e:
        raise ArtifactCorrupt(f"unreadable manifest ({e.strerror or e})") from None
    except ValueError as e:
        raise ArtifactCorrupt(f"unreadable manifest ({e})") from None
    if not isinstance(manifest, dict):
        raise ArtifactCorrupt("foreign manifest")
    return manifest


def _read_listed(dfd: int, files: dict, name: str) -> bytes:
    digest = files.get(name)
    if Path(name).name != name or name in (".", "..") or not isinstance(digest, str):
        raise ArtifactCorrupt(f"missing file {name}")
    try:
        data = fileio.read_regular(name, dir_fd=dfd)
    except FileNotFoundError:
        raise ArtifactCorrupt(f"missing file {name}") from None
    except OSError as e:
        raise ArtifactCorrupt(f"{name} is not a regular file ({e.strerror or e})") from None
    if keys.sha256_bytes(data) != digest:
        raise ArtifactCorrupt(f"checksum mismatch in {name}")
    return data


def read_artifact(directory: Path, names, private: bool = False) -> dict[str, bytes]:
    """The bytes of ``names`` in ``directory``, each checked against the manifest as it is read.

    No symlink is followed (the directory, the manifest, the files); ``private``: the
    directory must also pass ``check_private``.  Raises ``ArtifactCorrupt``.
    """
    try:
        dfd = _open_dir(directory)
    except FileNotFoundError:
        raise ArtifactCorrupt("missing") from None
    except OSError as e:
        raise ArtifactCorrupt(f"not a directory ({e.strerror or e})") from None
    try:
        if private:
            check_private(directory, "artifact directory", os.fstat(dfd))
        files = _manifest(dfd).get("files")
        if not isinstance(files, dict):
            raise ArtifactCorrupt("manifest lists no files")
        return {name: _read_listed(dfd, files, name) for name in names}
    finally:
        os.close(dfd)


def check_manifest(directory: Path, kind: str, key_field: str, expected_key: str, private: bool = False) -> str | None:
    """None if ``directory`` holds a valid artifact of ``expected_key``, else the reason.

    ``private`` (a cache directory): ``SettingError`` if others could write it.
    """
    try:
        dfd = _open_dir(directory)
    except FileNotFoundError:
        return "missing"
    except OSError as e:
        return f"not a directory ({e.strerror or e}; links are not followed)"
    try:
        if private:
            check_private(directory, "artifact directory", os.fstat(dfd))
        manifest = _manifest(dfd)
        if manifest.get("kind") != kind:
            return "foreign manifest"
        if manifest.get(key_field) != expected_key:
            return f"stale ({key_field} {str(manifest.get(key_field))[:12]} != {expected_key[:12]})"
        files = manifest.get("files")
        if not isinstance(files, dict) or not files:
            return "manifest lists no files"
        for name in files:
            _read_listed(dfd, files, name)
    except ArtifactCorrupt as e:
        return str(e)
    finally:
        os.close(dfd)
    return None


_PRIVATE: dict[str, Path] = {}  # digest -> this process's private copy of a verified library


def private_library(binary_dir: Path, library: str = LIBRARY) -> Path:
    """A private (0700 directory) copy of the library in ``binary_dir``, of exactly the bytes
    that matched the manifest; what ctypes and CasADi's ``external`` then load."""
    data = read_artifact(binary_dir, [library])[library]
    digest = keys.sha256_bytes(data)
    path = _PRIVATE.get(digest)
    if path is not None and path.is_file():
        return path
    base = Path(tempfile.mkdtemp(prefix="autobal-lib-"))  # 0700, ours
    atexit.register(shutil.rmtree, base, True)
    path = base / f"lib{digest[:16]}.so"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o500)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    _PRIVATE[digest] = path
    return path


def _emit_into(structure: Structure, directory: Path, bake: dict | None, replace: bool = False) -> Path:
    from ...derive.write import generate  # sympy enters here, on a cache miss only

    if sys.stderr.isatty():  # the only slow step a first use has (10-60 s): say so on a terminal
        print(f"autobal: deriving and generating the model {structure.slug()} (first use of this structure; "
              "under a minute)...", file=sys.stderr, flush=True)
    try:
        return generate(structure, directory, bake, replace=replace)
    except OSError as e:
        raise os_failure(directory, e, "cannot write the generated sources to") from None


def _discard(report: LoadReport, path: Path, text: str) -> None:
    warn_artifact(report, text)
    try:
        fileio.remove_entry(path)
    except OSError as e:
        raise os_failure(path, e, "cannot remove the rejected artifact") from None


def ensure_sources(structure: Structure, bake: dict | None = None, report: LoadReport | None = None) -> Path:
    """The directory of valid emitted sources for ``structure`` (generating if needed)."""
    report = report or LoadReport()
    key = keys.source_key(structure, bake)
    report.source_key = key
    if bake is None:
        d = generated_root() / structure.slug()
        if d.exists():
            why = check_manifest(d, SOURCES_KIND, "source_key", key)
            if why is None:
                report.source_dir, report.sources_reused = d, True
                return d
            if "stale" not in why:
                warn_artifact(report, f"artifact {d} rejected: {why}; regenerating")
    cached = cache_dir("src") / source_dir_name(structure, key)
    if _reusable(cached, SOURCES_KIND, "source_key", key, report, f"artifact {cached}", "regenerating"):
        report.source_dir, report.sources_reused = cached, True
        return cached
    out = _emit_into(structure, cached, bake)
    _verify_new(out, SOURCES_KIND, "source_key", key, f"generated sources {out} do not verify after writing")
    report.source_dir, report.sources_reused = out, False
    return out


def _reusable(directory: Path, kind: str, key_field: str, key: str, report: LoadReport, what: str, then: str) -> bool:
    """Whether the cache entry ``directory`` is a valid artifact of ``key``; an invalid one is removed."""
    if not os.path.lexists(directory):
        return False
    why = check_manifest(directory, kind, key_field, key, private=True)
    if why is None:
        return True
    _discard(report, directory, f"{what} rejected: {why}; {then}")
    return False


def _verify_new(directory: Path, kind: str, key_field: str, key: str, what: str) -> None:
    """An artifact just written must verify (else the machine is failing us: exit 4)."""
    why = check_manifest(directory, kind, key_field, key, private=True)
    if why is not None:
        raise EnvironmentFailure(f"{what} ({why}); fix: autobal cache clean")


def ensure_binary(source_dir: Path, source_key: str, slug: str, report: LoadReport | None = None) -> Path | None:
    """The directory of a valid compiled library for these sources, or None without a compiler.

    The binary key includes the hash of the exact C that is compiled (read once, verified).
    """
    report = report or LoadReport()
    if keys.compiler_identity(CC) is None:
        warn_artifact(report, f"no C compiler ({CC!r}): running the model in CasADi's virtual machine (slower)")
        return None
    c_bytes = read_artifact(source_dir, [C_SOURCE])[C_SOURCE]
    from .build import BuildError

    try:
        built, reused = ensure_library(slug, c_bytes, source_key, list(CFLAGS), report=report)
    except BuildError as e:
        warn_artifact(report, f"compilation failed, using CasADi's virtual machine: {str(e).splitlines()[0]}")
        return None
    report.binary_dir, report.binary_reused = built, reused
    return built


def ensure_library(slug: str, c_bytes: bytes, source_key: str, flags: list[str], libs=("-lm",),
                   library: str = LIBRARY, report: LoadReport | None = None, source_name: str = C_SOURCE) -> tuple[Path, bool]:
    """(directory, reused) of a valid library compiled from ``c_bytes`` in ``<cache>/bin``, keyed by
    ``keys.binary_inputs`` (source key, hash of the C, compiler, flags and libraries, platform).
    Raises ``build.BuildError`` when the compiler rejects the C (``EnvironmentFailure`` if it crashed)."""
    from .build import BuildError, build, key_flags

    report = report or LoadReport()
    bkey = keys.key_of(keys.binary_inputs(source_key, CC, key_flags(flags, libs), keys.sha256_bytes(c_bytes)))
    report.binary_key = bkey
    out = cache_dir("bin") / binary_dir_name(slug, bkey)
    if _reusable(out, BINARY_KIND, "binary_key", bkey, report, f"compiled library {out}", "rebuilding"):
        return out, True

    try:
        built = build(None, out, source_key, CC, flags, c_source=c_bytes, library=library, libs=libs,
                      source_name=source_name)
    except BuildError as e:
        if e.crashed:
            raise EnvironmentFailure(f"the C compiler {CC!r} crashed: {str(e).splitlines()[0]}") from None
        raise
    except OSError as e:
        raise os_failure(out, e, "cannot build the library in") from None
    _verify_new(built, BINARY_KIND, "binary_key", bkey, f"compiled library {built} does not verify after building")
    return built, False


def warn_artifact(report: LoadReport, text: str) -> None:
    report.notes.append(text)
    warnings.warn(text, ArtifactWarning, stacklevel=3)
