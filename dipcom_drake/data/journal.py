"""Crash-safe appends to one HDF5 file: a rollback journal beneath the HDF5 library.

HDF5 modifies a file in place (superblock, group B-trees and heaps) and a process killed
mid-write can leave it unreadable. SWMR mode cannot create new groups, and rewriting the
whole file per episode costs O(size). So the writer opens the dataset through h5py's
file-object driver with a `JournaledFile`, which, like SQLite's rollback journal, saves the
original bytes of every page of the committed file before HDF5 first overwrites it:

    commit start   <file>.journal  = header (original size)          written, fsynced
    each write     below original size: page originals appended to the journal, fsynced,
                   then the write; above it (the new episode's data): written directly
    commit         fsync <file>, unlink <file>.journal, fsync the folder   <- commit point
    recovery       journal present and no live writer: put the saved pages back, truncate to
                   the original size, fsync, unlink the journal (idempotent)

Killed at any moment (or on power loss), the file recovers to its last committed state. The
writer holds an exclusive flock on <file>.lock for its whole life, so a reader that finds a
journal and can take that lock knows its writer is dead and recovers the file itself.
"""

from __future__ import annotations

import fcntl
import os
import struct
import time
import zlib

from dipcom_drake.data.schema import DatasetError

PAGE_SIZE = 4096
_MAGIC = b"DIPJRNL1"
_HEADER = struct.Struct("<8sQI")  # magic, original file size, crc32 of (magic, size)
_RECORD = struct.Struct("<QII")  # page offset, length, crc32 of (offset, length, bytes)

# Tests only: called with a label at every point where a crash matters; it may kill the process.
_crash_hook = None


def _crash_point(label: str) -> None:
    if _crash_hook is not None:
        _crash_hook(label)


def journal_path(path: str) -> str:
    return os.fspath(path) + ".journal"


def lock_path(path: str) -> str:
    return os.fspath(path) + ".lock"


def fsync_dir(path: str) -> None:
    """Make a rename/unlink/create in the folder of `path` durable."""
    fd = os.open(os.path.dirname(os.path.abspath(path)) or ".", os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class WriterLock:
    """Exclusive flock on <file>.lock, held by a DatasetWriter for its whole life.

    The lock file stays on disk (deleting it would race with another process opening it).
    """

    def __init__(self, path: str):
        self.path = lock_path(path)
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_small(self._fd)
            os.close(self._fd)
            raise DatasetError(path, f"another process ({holder or 'unknown pid'}) is writing "
                                     f"this dataset (lock {self.path})") from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"pid {os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def _read_small(fd: int) -> str:
    try:
        return os.pread(fd, 64, 0).decode(errors="replace").strip()
    except OSError:
        return ""


class JournaledFile:
    """A read/write file object for h5py.File(fileobj) that journals overwritten pages.

    Use only while holding the WriterLock, and only after `recover(path)`:

        journaled = JournaledFile(path)
        try:
            with h5py.File(journaled, "r+") as h5:
                ...                     # any modification
            journaled.commit()
        except BaseException:
            journaled.rollback()
            raise
    """

    def __init__(self, path: str):
        self.path = os.fspath(path)
        self._fd = os.open(self.path, os.O_RDWR)
        self.original_size = os.fstat(self._fd).st_size
        self._pos = 0
        self._saved_pages: set[int] = set()
        self.error: BaseException | None = None
        try:
            self._journal_fd = os.open(journal_path(self.path),
                                       os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            os.close(self._fd)
            raise DatasetError(self.path, "a journal of an unfinished commit exists; "
                                          "recover() the file first") from None
        _crash_point("journal_created")
        header = _HEADER.pack(_MAGIC, self.original_size,
                              zlib.crc32(_MAGIC + struct.pack("<Q", self.original_size)))
        _write_all(self._journal_fd, header)
        _crash_point("journal_header_written")
        os.fsync(self._journal_fd)
        fsync_dir(self.path)
        _crash_point("journal_ready")
        self.pages_journaled = 0  # how many pages of the committed file were saved

    # The file-object interface h5py's driver uses ----------------------------------------
    # No exception may escape into HDF5's C code (h5py leaves it pending and the HDF5 handle
    # then cannot close). The first failure (an OSError, a KeyboardInterrupt, a test's crash
    # hook) is kept in `self.error` and later writes are discarded; `raise_error()` re-raises
    # it once h5py has closed, and the caller rolls back. After commit() or rollback() the
    # object is detached the same way: a late flush from a stray HDF5 handle never lands.
    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if whence == os.SEEK_SET:
            self._pos = offset
        elif whence == os.SEEK_CUR:
            self._pos += offset
        elif whence == os.SEEK_END:
            self._pos = self._guarded(lambda: os.fstat(self._fd).st_size, self._pos) + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def readinto(self, buffer) -> int:
        n = self._guarded(lambda: os.preadv(self._fd, [buffer], self._pos), 0)
        self._pos += n
        return n

    def read(self, size: int = -1) -> bytes:
        def read():
            n = size if size is not None and size >= 0 else \
                max(0, os.fstat(self._fd).st_size - self._pos)
            return os.pread(self._fd, n, self._pos)
        data = self._guarded(read, b"")
        self._pos += len(data)
        return data

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        start = self._pos
        self._pos += len(view)
        self._guarded(lambda: self._write(view, start), None)
        return len(view)

    def _write(self, view: memoryview, start: int) -> None:
        end = start + len(view)
        if start < self.original_size:
            self._save_pages(start, min(end, self.original_size))
        _crash_point("write")
        offset = 0
        while offset < len(view):
            offset += os.pwrite(self._fd, view[offset:], start + offset)

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size

        def truncate():
            if size < self.original_size:
                self._save_pages(size, self.original_size)
            os.ftruncate(self._fd, size)
        self._guarded(truncate, None)
        return size

    def flush(self) -> None:
        pass  # os-level writes are in the page cache already; commit() fsyncs

    def _guarded(self, operation, on_failure):
        if self._fd is None or self.error is not None:
            return on_failure
        try:
            return operation()
        except BaseException as e:  # noqa: B902 - see above: nothing may reach HDF5
            self.error = e
            return on_failure

    def raise_error(self) -> None:
        """Re-raise the first failure of a file operation, if any."""
        if self.error is not None:
            raise self.error

    # Journal --------------------------------------------------------------------------------
    def _save_pages(self, start: int, end: int) -> None:
        records = []
        for page in range(start // PAGE_SIZE, (end - 1) // PAGE_SIZE + 1):
            if page in self._saved_pages:
                continue
            offset = page * PAGE_SIZE
            original = os.pread(self._fd, min(PAGE_SIZE, self.original_size - offset), offset)
            crc = zlib.crc32(struct.pack("<QI", offset, len(original)) + original)
            records.append(_RECORD.pack(offset, len(original), crc) + original)
            self._saved_pages.add(page)
        if records:
            _write_all(self._journal_fd, b"".join(records))
            _crash_point("journal_appended")
            os.fsync(self._journal_fd)
            self.pages_journaled += len(records)

    def commit(self) -> None:
        """Make the modifications permanent (the file must be closed by h5py already)."""
        self.raise_error()
        os.fsync(self._fd)
        _crash_point("data_synced")
        os.close(self._journal_fd)
        self._journal_fd = None
        os.unlink(journal_path(self.path))  # the commit point
        os.close(self._fd)
        self._fd = None
        _crash_point("journal_unlinked")
        try:
            fsync_dir(self.path)
        except OSError:
            pass  # committed for every process; only durability across power loss is at stake

    def rollback(self) -> None:
        """Undo every modification since construction."""
        if self._journal_fd is not None:
            os.close(self._journal_fd)
            self._journal_fd = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        recover(self.path)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def recover(path: str) -> bool:
    """Roll an unfinished commit back; True when a journal was found. Caller ensures no writer.

    Idempotent: a recovery killed midway is redone by the next one.
    """
    path = os.fspath(path)
    jpath = journal_path(path)
    try:
        with open(jpath, "rb") as f:
            journal = f.read()
    except FileNotFoundError:
        return False
    if len(journal) < _HEADER.size:
        # Torn header: the file was not touched yet (it is written and fsynced first).
        _unlink_journal(jpath)
        return True
    magic, original_size, crc = _HEADER.unpack_from(journal, 0)
    if magic != _MAGIC or crc != zlib.crc32(magic + struct.pack("<Q", original_size)):
        raise DatasetError(path, f"{jpath} is not a journal of this code; inspect and remove it")
    records, position = [], _HEADER.size
    while position + _RECORD.size <= len(journal):
        offset, length, crc = _RECORD.unpack_from(journal, position)
        data = journal[position + _RECORD.size: position + _RECORD.size + length]
        if len(data) != length or crc != zlib.crc32(struct.pack("<QI", offset, length) + data):
            break  # torn tail: its page was never overwritten (fsync precedes the write)
        records.append((offset, data))
        position += _RECORD.size + length
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError as e:
        raise DatasetError(path, f"an unfinished commit must be rolled back but the file "
                                 f"cannot be opened for writing ({e})") from None
    try:
        for i, (offset, data) in enumerate(records):
            _crash_point(f"recover_page_{i}")
            os.pwrite(fd, data, offset)
        os.ftruncate(fd, original_size)
        os.fsync(fd)
    finally:
        os.close(fd)
    _crash_point("recovered")
    _unlink_journal(jpath)
    return True


def _unlink_journal(jpath: str) -> None:
    os.unlink(jpath)
    fsync_dir(jpath)


def recover_for_reading(path: str, wait_s: float = 60.0) -> bool:
    """Before a reader opens `path`: roll back a dead writer's commit, or wait out a live one.

    The writer lock is held during the rollback, so a writer starting meanwhile waits for it.
    Returns True when it rolled a commit back.
    """
    deadline = time.monotonic() + wait_s
    while os.path.exists(journal_path(path)):
        fd = _open_lock_file(path)
        try:
            if fd is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise DatasetError(path, f"a writer is committing an episode "
                                                 f"(journal present) for over {wait_s} s") from None
                    time.sleep(0.05)
                    continue
            return recover(path)
        finally:
            if fd is not None:
                os.close(fd)  # releases the lock
    return False


def _open_lock_file(path: str) -> int | None:
    """An fd to flock the writer lock with; None where no writer could have one."""
    try:
        return os.open(lock_path(path), os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        pass
    try:
        return os.open(lock_path(path), os.O_RDONLY)  # flock needs no write permission
    except FileNotFoundError:
        return None  # a read-only folder without a lock file: no writer can run here
    except OSError as e:
        raise DatasetError(path, f"cannot check the writer lock {lock_path(path)} ({e})") from None
