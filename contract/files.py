"""File access the cache relies on: no symlink followed, atomic writes and publication.

- ``read_regular`` / ``open_regular``: a regular file read through a descriptor opened
  with ``O_NOFOLLOW`` (a symlink, FIFO or device is refused without blocking);
- ``atomic_write``: a temporary file in the same directory, then a rename;
- ``staging_directory`` / ``publish_directory`` / ``replace_directory``: a directory
  filled under a lock and published by one rename; ``remove_stale_staging`` removes
  what a killed process left;
- ``open_directory_path``: a directory reached from ``/`` one descriptor at a time, every
  directory on the way checked (``path_problem``: none another user could write or swap).
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import stat
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from .keys import sha256_bytes


def open_regular(path, dir_fd: int | None = None) -> int:
    """A read-only descriptor of the regular file ``path``; a symlink or a special file
    (FIFO, device, directory) is refused with ``OSError``, without blocking on it."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK, dir_fd=dir_fd)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_fd(fd: int, limit: int | None = None) -> bytes:
    """Everything in ``fd`` from offset 0 (``OSError`` EFBIG past ``limit`` bytes)."""
    parts, offset = [], 0
    while True:
        chunk = os.pread(fd, 1 << 20, offset)
        if not chunk:
            return b"".join(parts)
        parts.append(chunk)
        offset += len(chunk)
        if limit is not None and offset > limit:
            raise OSError(errno.EFBIG, f"larger than {limit} bytes")


def read_regular(path, dir_fd: int | None = None, limit: int | None = None) -> bytes:
    """The bytes of the regular file ``path`` (no symlink followed in its last component)."""
    fd = open_regular(path, dir_fd)
    try:
        return read_fd(fd, limit)
    finally:
        os.close(fd)


def sha256_file(path: Path) -> str:
    """sha256 of a regular file, opened without following a symlink (``read_regular``)."""
    return sha256_bytes(read_regular(path))


def current_umask() -> int:
    """The process's umask, read without changing it (``os.umask`` sets it while it reads, which
    another thread could see): Linux's /proc/self/status, else the set-and-restore."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write ``path`` via a temporary file in the same directory and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        os.chmod(tmp, 0o666 & ~current_umask())  # as open() would make it (mkstemp's is 0600)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


STAGE_MARK, LOCK_NAME = ".stage-", ".lock"


@contextmanager
def staging_directory(final: Path):
    """A fresh temporary sibling of ``final`` to fill; removed if the block raises.

    The caller publishes it (``publish_directory`` or ``replace_directory``) inside the block.
    While the block runs the directory holds a lock file locked by this process (and its
    name carries the process id), so ``remove_stale_staging`` can tell a build that is
    still running from one that was killed.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}{STAGE_MARK}{os.getpid()}-", dir=final.parent))
    lock = os.open(tmp / LOCK_NAME, os.O_CREAT | os.O_WRONLY | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        os.close(lock)


STAGE_GRACE = 60.0  # seconds: an unlocked staging directory younger than this may be one being set up


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stage_pid(name: str) -> int | None:
    """The process id in a staging (or replaced) directory's name, else None."""
    for mark in (STAGE_MARK, ".old-"):
        if name.startswith(".") and mark in name:
            digits = name.rsplit(mark, 1)[1].split("-", 1)[0]
            return int(digits) if digits.isdigit() else None
    return None


def _ignore_missing(func, path, exc) -> None:
    if not isinstance(exc, FileNotFoundError):  # removed meanwhile by another process: fine
        raise exc


def remove_entry(path: Path, dir_fd: int | None = None) -> None:
    """Remove a file, a symlink (never what it points to) or a directory tree (what another process
    removes meanwhile is no error); ``dir_fd``: ``path`` is relative to that directory's descriptor."""
    try:
        st = os.stat(path, dir_fd=dir_fd, follow_symlinks=False)
        if stat.S_ISDIR(st.st_mode):
            shutil.rmtree(path, dir_fd=dir_fd, onexc=_ignore_missing)
        else:
            os.unlink(path, dir_fd=dir_fd)
    except FileNotFoundError:
        return


def _stale(path: Path, pid: int, grace: float) -> bool:
    """Whether no live process holds the staging directory ``path`` (named after ``pid``).

    Its lock file held: live.  Otherwise (the lock free or no lock file): stale when the
    process named is gone, or when it is older than ``grace`` (the process id may have been
    reused by an unrelated process; a builder holds its lock from the first instant after
    creating the directory, so only a directory being set up is unlocked and young).
    """
    try:
        fd = os.open(path / LOCK_NAME, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError:
        fd = None
    if fd is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False  # a live build holds it
        except OSError:
            pass
        finally:
            os.close(fd)
    if not _pid_alive(pid):
        return True
    try:
        age = time.time() - os.lstat(path).st_mtime
    except OSError:
        return False
    return age > grace


def remove_stale_staging(parent: Path, grace: float = STAGE_GRACE) -> list[Path]:
    """Remove the staging directories under ``parent`` that no live process holds (``_stale``)."""
    removed = []
    try:
        entries = list(os.scandir(parent))
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for entry in entries:
        pid = stage_pid(entry.name)
        if pid is None:
            continue
        path = Path(entry.path)
        if entry.is_dir(follow_symlinks=False) and not _stale(path, pid, grace):
            continue
        try:
            remove_entry(path)
            removed.append(path)
        except OSError:
            pass
    return removed


def publish_directory(tmp: Path, final: Path) -> Path:
    """Move a fully written ``tmp`` directory to ``final`` atomically.

    If another process published ``final`` first, ours is discarded and theirs kept
    (both were built from the same key; the caller verifies what it then loads).  A
    symlink at ``final`` is removed, never followed.  Returns ``final``.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    Path(tmp, LOCK_NAME).unlink(missing_ok=True)
    if os.path.islink(final):
        os.unlink(final)
    try:
        os.rename(tmp, final)
    except OSError:
        if not final.exists() or os.path.islink(final):
            raise
        shutil.rmtree(tmp, ignore_errors=True)
    return final


def replace_directory(tmp: Path, final: Path) -> Path:
    """Move ``tmp`` to ``final``, replacing an existing ``final`` (old copy removed after)."""
    final.parent.mkdir(parents=True, exist_ok=True)
    Path(tmp, LOCK_NAME).unlink(missing_ok=True)
    if os.path.islink(final):
        os.unlink(final)
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}")
        os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, final)
    return final


# -- a directory reached by descriptors ------------------------------------------------------------


class UntrustedPath(Exception):
    """A directory on a path (``path``) could be written or swapped by another user."""

    def __init__(self, message: str, path: str):
        super().__init__(message)
        self.path = path


_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC


def _group_is_mine_alone(gid: int) -> bool:
    """Whether the group ``gid`` is this user's own (its primary group, no other member listed)."""
    if gid != os.getegid():
        return False
    try:
        import grp
        import pwd

        return set(grp.getgrgid(gid).gr_mem) <= {pwd.getpwuid(os.geteuid()).pw_name}
    except (ImportError, KeyError):
        return False


def path_problem(st: os.stat_result) -> str | None:
    """Why a directory (its ``fstat``) on the way to a cache lets another user change what is below
    it, else None: it must be owned by this user or root, and writable by no one else unless it is
    sticky and owned by root (like ``/tmp``).  The rule of ssh's StrictModes."""
    me = os.geteuid()
    if st.st_uid not in (0, me):
        return f"is owned by uid {st.st_uid}"
    mode = stat.S_IMODE(st.st_mode)
    others = mode & 0o002 or (mode & 0o020 and not _group_is_mine_alone(st.st_gid))
    if others and not (mode & stat.S_ISVTX and st.st_uid == 0):
        return f"is writable by others (mode {mode:04o})"
    return None


def open_directory_at(dir_fd: int, name: str, create: bool = False, mode: int = 0o700) -> int | None:
    """A descriptor of the directory ``name`` in the directory ``dir_fd`` (``O_NOFOLLOW``: a symlink
    there raises ``OSError`` ELOOP or ENOTDIR), or None if it is missing and not ``create``
    (else it is made with ``mode``, or found made by another process)."""
    try:
        return os.open(name, _DIR_FLAGS, dir_fd=dir_fd)
    except FileNotFoundError:
        if not create:
            return None
        try:
            os.mkdir(name, mode, dir_fd=dir_fd)
        except FileExistsError:
            pass
        return os.open(name, _DIR_FLAGS, dir_fd=dir_fd)


def open_directory_path(path, create: bool = False, mode: int = 0o700) -> int | None:
    """A descriptor (``O_DIRECTORY``) of the directory ``path``, or None if it is missing and not ``create``.

    The path is walked from ``/`` one component at a time, each opened relative to the
    descriptor of the one before with ``O_NOFOLLOW``, so nothing is looked up twice by name.
    Every directory a name is looked up in must pass ``path_problem`` (``UntrustedPath``
    otherwise); the last one is the caller's to check (``os.fstat`` of the descriptor).  A
    symlink on the way is followed only if it is owned by this user or root (it sits in a
    checked directory, so no one else can replace it); its target is walked the same way.
    ``create``: missing directories are made (``mode``).  Other failures raise ``OSError``.
    """
    path = os.path.abspath(os.fspath(path))
    pending = [c for c in reversed(path.split("/")) if c]
    stack: list[tuple[int, str, bool]] = []  # (descriptor, path shown, checked)

    def reset():
        while stack:
            os.close(stack.pop()[0])
        stack.append((os.open("/", _DIR_FLAGS), "/", False))

    links = 0
    try:
        reset()
        while pending:
            name = pending.pop()
            if name == ".":
                continue
            if name == "..":
                if len(stack) > 1:
                    os.close(stack.pop()[0])
                continue
            dfd, shown, checked = stack[-1]
            if not checked:
                why = path_problem(os.fstat(dfd))
                if why:
                    raise UntrustedPath(f"{shown} {why}", shown)
                stack[-1] = (dfd, shown, True)
            here = os.path.join(shown, name)
            try:
                fd = open_directory_at(dfd, name, create, mode)
                if fd is None:
                    return None
            except OSError as e:
                if e.errno not in (errno.ELOOP, errno.ENOTDIR):
                    raise
                st = os.stat(name, dir_fd=dfd, follow_symlinks=False)
                links += 1
                if stat.S_ISDIR(st.st_mode) and links <= 40:  # it changed between the two looks: again
                    pending.append(name)
                    continue
                if not stat.S_ISLNK(st.st_mode):
                    raise NotADirectoryError(errno.ENOTDIR, "not a directory", here) from None
                if links > 40:
                    raise OSError(errno.ELOOP, "too many levels of symbolic links", path) from None
                if st.st_uid not in (0, os.geteuid()):
                    raise UntrustedPath(f"{here} is a symlink owned by uid {st.st_uid}", here) from None
                try:
                    target = os.readlink(name, dir_fd=dfd)
                except OSError as e2:
                    if e2.errno not in (errno.EINVAL, errno.ENOENT):
                        raise
                    pending.append(name)  # no longer a link: look again
                    continue
                if target.startswith("/"):
                    reset()
                pending.extend(c for c in reversed(target.split("/")) if c)
                continue
            stack.append((fd, here, False))
        fd = stack.pop()[0]
        return fd
    finally:
        while stack:
            os.close(stack.pop()[0])
