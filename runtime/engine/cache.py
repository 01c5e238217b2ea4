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
user and writable by no one else, and no directory on the root's path up to ``/`` may be
writable by another user unless it is sticky and owned by root (like ``/tmp``), otherwise
``SettingError`` (exit 2, naming the path and the fix).  The cache is walked by
descriptors: the root is reached from ``/`` one ``O_NOFOLLOW`` descriptor at a time
(``files.open_directory_path``) and checked with ``fstat``; every entry below it is
opened relative to those descriptors (``_open_dir``; each use walks again from ``/``),
never by a path looked up once and trusted later, so a directory swapped above it
changes nothing.  No symlink inside the cache is followed: an
artifact directory or file that is a symlink is rejected and replaced.  Every file is
read through a descriptor and checked against its manifest at the moment it is used
(``read_artifact``); the library is loaded from a private copy of exactly the verified
bytes (``private_library``), by ctypes and by CasADi's ``external`` alike.  Reading a
verified cache needs no write permission, and listing one creates nothing.  Staging
directories of killed builds are removed once no live process holds their lock.
"""

from __future__ import annotations

import atexit
import errno
import json
import math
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
_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC  # a directory, never through a link
_ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EIO}


class ArtifactCorrupt(RuntimeError):
    """A file did not match its manifest when it was read for use."""


class ArtifactVanished(EnvironmentFailure):
    """An artifact just written was gone when it was checked (a concurrent ``autobal cache clean``):
    the caller builds it again."""


VANISHED_RETRIES = 4  # builds of one artifact that a concurrent clean may remove before the caller gives up


def vanished(why: str) -> bool:
    """Whether the reason an artifact failed its check is that it is (being) removed."""
    return why in ("missing", "no manifest") or why.startswith("missing file")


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


def _untrusted_path(root: Path, e: fileio.UntrustedPath) -> SettingError:
    return SettingError(f"cache directory {root} is unsafe: on its path, {e}, so another user could swap the cache "
                        "for theirs; fix: set AUTOBAL_CACHE_DIR to a directory whose parents only you and root can "
                        "write (a sticky root-owned one such as /tmp is fine)")


def open_root(create: bool = True) -> int | None:
    """A descriptor of the cache root, reached from ``/`` by descriptors (``files.open_directory_path``:
    no directory on its path another user could write or swap) and checked with ``check_private``;
    None if it is missing and not ``create`` (then nothing is made).  Reading needs no write
    permission: a read-only cache is used as it is."""
    root = cache_root()
    try:
        fd = fileio.open_directory_path(root, create=create)
    except fileio.UntrustedPath as e:
        raise _untrusted_path(root, e) from None
    except (FileExistsError, NotADirectoryError):
        raise SettingError(f"cache directory {root} is not a directory; fix: set AUTOBAL_CACHE_DIR to a directory") from None
    except OSError as e:
        raise os_failure(root, e) from None
    return None if fd is None else _private_fd(root, fd)


def _private_fd(shown: Path, fd: int) -> int:
    """``fd``, a cache directory's descriptor, once ``check_private`` passes (closed if not)."""
    try:
        check_private(shown, "cache directory", os.fstat(fd))
    except BaseException:
        os.close(fd)
        raise
    return fd


def _open_sub(root_fd: int, sub: str, create: bool) -> int | None:
    """A descriptor of ``<cache>/<sub>`` opened relative to the root's, checked like the root; a
    symlink there is removed (``create``) or treated as missing."""
    shown = cache_root() / sub
    try:
        try:
            fd = fileio.open_directory_at(root_fd, sub, create)
            if fd is None:
                return None
        except OSError as e:
            if e.errno not in (errno.ELOOP, errno.ENOTDIR):
                raise
            mode = os.stat(sub, dir_fd=root_fd, follow_symlinks=False).st_mode
            if stat.S_ISDIR(mode):  # it changed between the two looks
                fd = os.open(sub, _DIR_FLAGS, dir_fd=root_fd)
            elif not stat.S_ISLNK(mode):
                raise
            elif not create:
                return None
            else:
                os.unlink(sub, dir_fd=root_fd)
                os.mkdir(sub, 0o700, dir_fd=root_fd)
                fd = os.open(sub, _DIR_FLAGS, dir_fd=root_fd)
    except (FileExistsError, NotADirectoryError):
        raise SettingError(f"cache directory {shown} is not a directory; fix: remove it") from None
    except OSError as e:
        raise os_failure(shown, e) from None
    return _private_fd(shown, fd)


def secure_root(create: bool = True) -> Path | None:
    """The cache root, checked (``open_root``); created 0700 if missing and ``create``, else None."""
    fd = open_root(create)
    if fd is None:
        return None
    os.close(fd)
    return cache_root()


def cache_dir(sub: str, create: bool = True, clean_staging: bool = True) -> Path | None:
    """``<cache>/<sub>`` (src or bin), checked like the root (None if missing and not ``create``);
    ``clean_staging``: stale staging directories removed."""
    root_fd = open_root(create)
    if root_fd is None:
        return None
    try:
        fd = _open_sub(root_fd, sub, create)
    finally:
        os.close(root_fd)
    if fd is None:
        return None
    os.close(fd)
    d = cache_root() / sub
    if clean_staging:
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


def _cache_location(directory: Path) -> tuple[str, str] | None:
    """(sub, name) if ``directory`` is ``<cache>/<sub>/<name>`` (as ``cache_dir`` spells it), else None."""
    d = Path(directory)
    if d.parent.name in ("src", "bin") and d.name not in ("", ".", "..") and d.parent.parent == cache_root():
        return d.parent.name, d.name
    return None


def _open_dir(directory: Path) -> tuple[int, bool]:
    """(descriptor, in the cache) of an artifact directory, never through a symlink.

    A cache entry is opened relative to descriptors of the cache root and its ``src``/``bin``
    (reached and checked by ``open_root``), never by its path, so swapping a directory above it
    changes nothing; ``OSError`` (``FileNotFoundError`` if missing) or ``SettingError``.
    """
    where = _cache_location(directory)
    if where is None:
        return os.open(directory, _DIR_FLAGS), False
    root_fd = open_root(create=False)
    if root_fd is None:
        raise FileNotFoundError(errno.ENOENT, "no cache directory", str(directory))
    try:
        sub_fd = _open_sub(root_fd, where[0], create=False)
    finally:
        os.close(root_fd)
    if sub_fd is None:
        raise FileNotFoundError(errno.ENOENT, "missing", str(directory))
    try:
        return os.open(where[1], _DIR_FLAGS, dir_fd=sub_fd), True
    finally:
        os.close(sub_fd)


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

    No symlink is followed (the directory, the manifest, the files); ``private`` (always so for a
    cache entry): the directory must also pass ``check_private``.  Raises ``ArtifactCorrupt``.
    """
    try:
        dfd, in_cache = _open_dir(directory)
    except FileNotFoundError:
        raise ArtifactCorrupt("missing") from None
    except OSError as e:
        raise ArtifactCorrupt(f"not a directory ({e.strerror or e})") from None
    try:
        if private or in_cache:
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
        dfd, in_cache = _open_dir(directory)
    except FileNotFoundError:
        return "missing"
    except OSError as e:
        return f"not a directory ({e.strerror or e}; links are not followed)"
    try:
        if private or in_cache:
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
    """A private copy of the library in ``binary_dir``, of exactly the bytes that matched the manifest
    as they were read through the verified descriptors (``read_artifact``); what ctypes and CasADi's
    ``external`` then load.

    The copy is a file created (``O_EXCL``) in a fresh 0700 directory of ours (checked by ``fstat``
    of its descriptor), removed at exit.  It is loaded as ``/proc/self/fd/N/<name>``, N that
    directory's descriptor (kept open), so the temporary directory's path is never looked up
    again (a ``$TMPDIR`` someone else could swap changes nothing); without ``/proc``, by its path.
    """
    data = read_artifact(binary_dir, [library])[library]
    digest = keys.sha256_bytes(data)
    path = _PRIVATE.get(digest)
    if path is not None and path.is_file():
        return path
    base = tempfile.mkdtemp(prefix="autobal-lib-")  # 0700, ours
    atexit.register(shutil.rmtree, base, True)
    name = f"lib{digest[:16]}.so"  # CasADi's external wants the suffix
    dfd = os.open(base, _DIR_FLAGS)
    keep = False
    try:
        st = os.fstat(dfd)
        if st.st_uid != os.geteuid() or stat.S_IMODE(st.st_mode) & 0o077:  # not the directory mkdtemp made
            raise SettingError(f"the temporary directory {base} changed under autobal; fix: set TMPDIR to a "
                               "directory of yours")
        fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o500, dir_fd=dfd)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
        finally:
            os.close(fd)
        if os.path.isdir(f"/proc/self/fd/{dfd}"):
            path, keep = Path(f"/proc/self/fd/{dfd}") / name, True  # the descriptor stays open
        else:
            path = Path(base) / name
    finally:
        if not keep:
            os.close(dfd)
    _PRIVATE[digest] = path
    return path


#: The first use of a structure (derivation and emission, then the compile of the emitted C), measured
#: with gcc 12 -O2 on this project's 2-core machine while a test suite ran beside it: wall seconds, and
#: in brackets the CPU seconds (what a machine with a free core takes); n_dof = 3 + modes x blades + balls.
#:
#:   blades modes balls  n_dof   C (MB)   derive+emit     compile        total
#:      4     3     2      17     0.37     1.7 *           3.2           4.9    (* with sympy's import)
#:      8     3     1      28     0.42     2.2             3.7           5.9
#:     16     1     2      21     0.30     0.3             3.2           3.5
#:     16     3     2      53     0.59     0.8             9.2          10.0
#:     16     5     2      85     1.32     4.3            19.1          23.4
#:     32     3     2     101     1.00     1.4 (0.9)      19.3 (13.0)   20.7 (13.9)
#:     64     3     2     197     2.17     1.9 (1.2)      44.4 (29.3)   46.3 (30.5)
#:    128     3     2     389     5.90     3.1           134.7         137.8
#:    256     3     2     773    20.14    10.2 (5.7)     480.5 (265)   491   (271)
#:
#: The compile dominates; it is linear in the C (13 CPU s per MB), and the C grows about as n_dof^2
#: (the hub couples to every blade).  FIRST_USE_S + n_dof (FIRST_USE_S_PER_DOF + n_dof
#: FIRST_USE_S_PER_DOF2) fits the CPU column (n_dof 101, 389, 773: 14, ~81, 271 s) within 15 %.
FIRST_USE_S = 6.0
FIRST_USE_S_PER_DOF = 0.04
FIRST_USE_S_PER_DOF2 = 3.9e-4
DERIVE_S = (1.0, 0.006)  # the derivation and emission alone (the estimate of that step's bar): s, s per n_dof


def first_use_seconds(structure: Structure) -> float:
    """The estimated time of a structure's first use (derivation, emission and compile) on a free core, s."""
    n = structure.n_dof
    return FIRST_USE_S + n * (FIRST_USE_S_PER_DOF + n * FIRST_USE_S_PER_DOF2)


def first_use_notice(structure: Structure) -> str:
    """The line a first use prints on a terminal, with its estimated duration."""
    t = first_use_seconds(structure)
    minutes = math.ceil(t / 60)
    when = "under a minute" if t < 50 else "about a minute" if minutes == 1 else f"about {minutes} minutes"
    return (f"autobal: deriving, generating and compiling the model {structure.slug()} (first use of this structure, "
            f"{structure.n_dof} coordinates; {when} on an otherwise idle machine)...")


def _emit_into(structure: Structure, directory: Path, bake: dict | None, replace: bool = False) -> Path:
    from ...derive.write import generate  # sympy enters here, on a cache miss only
    from .build import timed_progress

    if sys.stderr.isatty():  # the only slow step a first use has: say so on a terminal
        print(first_use_notice(structure), file=sys.stderr, flush=True)
    try:
        with timed_progress(f"derive {structure.slug()}", DERIVE_S[0] + DERIVE_S[1] * structure.n_dof):
            return generate(structure, directory, bake, replace=replace)
    except OSError as e:
        raise os_failure(directory, e, "cannot write the generated sources to") from None


def remove_artifact(path: Path) -> None:
    """Remove the cache entry ``path`` by descriptors from the checked root (never through a path
    someone could have swapped); anything outside the cache (``generated/``) is left alone."""
    where = _cache_location(path)
    if where is None:
        return
    root_fd = open_root(create=False)
    if root_fd is None:
        return
    try:
        sub_fd = _open_sub(root_fd, where[0], create=False)
    finally:
        os.close(root_fd)
    if sub_fd is None:
        return
    try:
        fileio.remove_entry(where[1], dir_fd=sub_fd)
    finally:
        os.close(sub_fd)


def _discard(report: LoadReport, path: Path, text: str) -> None:
    warn_artifact(report, text)
    try:
        remove_artifact(path)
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
    if why is not None and vanished(why):
        raise ArtifactVanished(f"{what} (removed at once, by a concurrent `autobal cache clean`?); fix: run again")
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

    for attempt in range(VANISHED_RETRIES):
        try:
            built = build(None, out, source_key, CC, flags, c_source=c_bytes, library=library, libs=libs,
                          source_name=source_name)
        except BuildError as e:
            if e.crashed:
                raise EnvironmentFailure(f"the C compiler {CC!r} crashed: {str(e).splitlines()[0]}") from None
            raise
        except OSError as e:
            raise os_failure(out, e, "cannot build the library in") from None
        try:
            _verify_new(built, BINARY_KIND, "binary_key", bkey, f"compiled library {built} does not verify after building")
        except ArtifactVanished:
            if attempt == VANISHED_RETRIES - 1:
                raise
            continue
        return built, False


def warn_artifact(report: LoadReport, text: str) -> None:
    report.notes.append(text)
    warnings.warn(text, ArtifactWarning, stacklevel=3)
