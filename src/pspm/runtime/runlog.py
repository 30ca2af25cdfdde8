"""Crash-safe run logs of a real-time side: CSV rows appended as the loop makes them and written
to disk at least once a second, so that a SIGKILL (or an OOM kill, or a power loss) leaves every
file parseable up to its last second.

A ``RowStream`` formats each row as text when it is added (a few microseconds, spread over the
ticks) and writes what it holds with one ``os.write`` per flush, only ever whole rows; a write
that fails (a full disk: ``ENOSPC``) truncates the file back to its last whole row and raises
``LogFull`` with one line naming the file.  ``RunLogs`` holds the streams of one run directory
and flushes them together every ``FLUSH`` s.

May import numpy only.
"""
import errno
import os

#: [s] most time between two writes of the rows to disk
FLUSH = 0.5


class LogFull(OSError):
    """A run log could not be written (a full disk, a read-only file system...): the run stops."""


class RowStream:
    """One CSV file written row by row.

    Parameters
    ----------
    path : pathlib.Path
        The file (created or truncated; its header written at once).
    cols : sequence of str
        Column names.
    fmts : sequence of str
        A %-format per column (``"%.17g"``, ``"%d"``, ``"%s"``...).
    """

    def __init__(self, path, cols, fmts):
        self.path = path
        self._fmt = ",".join(fmts) + "\n"
        self._buf = []
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._size = 0
        self.rows = 0
        self._write((",".join(cols) + "\n").encode())

    def add(self, values):
        """Append one row (a sequence of values, one per column)."""
        self._buf.append(self._fmt % tuple(values))
        self.rows += 1

    def flush(self):
        """Write the rows held (whole rows only); ``LogFull`` if the disk refuses them."""
        if self._buf:
            data = "".join(self._buf).encode()
            self._buf.clear()
            self._write(data)

    def _write(self, data):
        view = memoryview(data)
        try:
            while view:
                n = os.write(self._fd, view)
                if n == 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                view = view[n:]
        except OSError as exc:
            try:
                os.ftruncate(self._fd, self._size)      # never a partial row at the end
            except OSError:
                pass
            raise LogFull(exc.errno, f"cannot write {self.path}: {exc.strerror or exc}") from None
        self._size += len(data)

    def close(self):
        """Flush and close (the file is complete)."""
        if self._fd is None:
            return
        try:
            self.flush()
        finally:
            os.close(self._fd)
            self._fd = None


class RunLogs:
    """The streams of one run directory, flushed together at least every ``FLUSH`` s."""

    def __init__(self):
        self.streams = {}
        self._t = None
        self.failed = None        # the LogFull message once a write failed (nothing more is written)

    def open(self, name, path, cols, fmts):
        s = self.streams[name] = RowStream(path, cols, fmts)
        return s

    def due(self, now):
        """Whether a flush is due at ``now`` [s]."""
        if self._t is None:
            self._t = now
        return self.failed is None and now - self._t >= FLUSH

    def flush(self, now=None):
        """Write every stream's rows; ``LogFull`` (once) if one fails."""
        if self.failed is not None:
            return
        self._t = now if now is not None else self._t
        try:
            for s in self.streams.values():
                s.flush()
        except LogFull as exc:
            self.failed = str(exc)
            raise

    def close(self):
        """Flush and close every stream (after a failure: close only)."""
        first = None
        for s in self.streams.values():
            try:
                if self.failed is not None:
                    s._buf.clear()
                s.close()
            except LogFull as exc:
                self.failed = self.failed or str(exc)
                first = first or exc
        if first is not None:
            raise first
