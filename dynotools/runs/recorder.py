"""The recorder of a replay: a fan-out of one run to writers picked by file suffix.

``Recorder(["run.mcap", "run.mf4", "run.blf"], ...)`` writes the run to each file with the writer of its
suffix (:func:`dynotools.runs.writers.writer_for`: MCAP, MF4, CSV, BLF, ASC, TRC, candump), the way
python-can's ``Logger`` picks a writer, and feeds the live view's sinks. Views
(:class:`dynotools.runs.targetview.TargetView`) add topics derived from the others (the look-ahead and
the tolerance band), written and fed to the sinks like the replay's own. MCAP is the crash-safe
format: its chunks reach the disk at least every ``flush_interval_s``; README.md says what each other
format keeps when the process is killed.

The writers run on one thread behind a queue: :meth:`Recorder.put` only enqueues, so the replay's send
loop does not wait for JSON encoding, compression or the disk. The replay talks to the recorder through
:meth:`~Recorder.put`, :meth:`~Recorder.event`, :meth:`~Recorder.add_summary`, :meth:`~Recorder.close`
and :attr:`~Recorder.write_error`.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
import time

from ..errors import InputError
from ..fileio import check_distinct_paths, default_file_mode, replace_with
from .schema import DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL_S, EVENTS_TOPIC, WARNING, log_message
from .writers import format_name, writer_for


#: queue items that are not messages
_SUMMARY, _FLUSH = object(), object()


def _as_paths(paths) -> list:
    if paths is None:
        return []
    if isinstance(paths, (str, os.PathLike)):
        return [paths]
    return list(paths)


class Recorder:
    """Writes one run to files (one writer per file, by suffix) from a background thread.

    Parameters
    ----------
    paths : path, list of paths, or None
        The files, or None (or []) for no file (only the ``sinks``). Each is written under a temporary
        name beside it and renamed on :meth:`close`, so a good older file is only replaced by a complete
        new one.
    metadata : dict
        Values for the ``dynotools`` metadata (non-strings are stored as JSON).
    attachments : list of (name, media_type, bytes)
        Files to attach (target cycle CSV, profile, DBC), in the formats that keep attachments.
    sinks : list of callables, optional
        Also called as ``sink(topic, log_time_ns, message)`` on the writer thread (the live view).
    views : list of callables, optional
        Called as ``view(topic, log_time_ns, message)`` on the writer thread with each message queued;
        the ``(topic, log_time_ns, message)`` items it returns are written and fed to the sinks after
        it. A view that raises is dropped, with a warning on /events (the log goes on).
    overwrite : bool
        Replace existing files (on :meth:`close`, with the complete new ones). Without it an existing
        file is refused up front (:class:`InputError`), before anything is run or written.

    A write that fails (disk full, I/O error) is noticed by the writer thread within about
    ``flush_interval_s``: :attr:`write_error` then holds one line naming the file and the OS error,
    nothing more is written to that file, :meth:`put` and :meth:`event` keep accepting (and feeding the
    sinks and the other files), and :meth:`close` does not raise: it leaves the part already written at
    the writer's temporary path (:attr:`temporary_paths`) and returns the error. A path itself only ever
    receives a complete file.
    """

    def __init__(self, paths, metadata: dict, attachments=(), chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S, sinks=(), overwrite: bool = False,
                 views=()):
        self.paths = _as_paths(paths)
        self._queue = queue.SimpleQueue()
        self._sinks = list(sinks)
        self._views = list(views)
        self._flush_interval_s = flush_interval_s
        #: one line (file and OS error) once a write has failed, else None; polled by the replay
        self.write_error: str | None = None
        self.errors = {}        # writer -> the exception that stopped it (OSError, or a bug's exception)
        self.messages_written = 0
        kinds = [writer_for(p) for p in self.paths]          # an unknown suffix is refused before any file
        check_distinct_paths(outputs=[("log", p) for p in self.paths])
        for path in self.paths:
            if not overwrite and os.path.lexists(path):
                raise InputError(f"{path}: exists; pass overwrite to replace it, or a fresh name")
        self.writers = []
        for path, kind in zip(self.paths, kinds):
            self.writers.append(self._open(kind, path, metadata, attachments, chunk_size))
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="log-writer", daemon=True)
        self._thread.start()

    def _open(self, kind, path, metadata, attachments, chunk_size):
        try:
            return kind(path, metadata, attachments, chunk_size=chunk_size)
        except (OSError, InputError) as err:
            for writer in self.writers:
                writer.abandon()
            if isinstance(err, InputError):
                raise
            raise InputError(f"{path}: cannot write the {format_name(path)} log: {err.strerror or err}") from None

    @property
    def temporary_paths(self) -> dict:
        """path -> the temporary file its writer fills (renamed over the path on a good :meth:`close`)."""
        return {w.path: w.temporary_path for w in self.writers}

    @property
    def temporary_path(self):
        """The temporary file of the first path (the MCAP log of a replay), or None without a file."""
        return self.writers[0].temporary_path if self.writers else None

    # -------------------------------------------------------------- producer side (cheap)

    def put(self, topic: str, log_time_ns: int, message: dict) -> None:
        """Queue one message (any thread). Never blocks, and never raises, even after a write error."""
        self._queue.put((topic, log_time_ns, message))

    def event(self, level: int, text: str, log_time_ns: int | None = None, name: str = "dynotools") -> None:
        """Queue a ``foxglove.Log`` event on /events."""
        t = time.time_ns() if log_time_ns is None else int(log_time_ns)
        self.put(EVENTS_TOPIC, t, log_message(t, level, text, name))

    def add_summary(self, summary: dict) -> None:
        """Queue the ``dynotools.summary`` metadata (written in order with the messages)."""
        self._queue.put((_SUMMARY, 0, dict(summary)))

    def flush(self) -> None:
        """Queue a flush of every file (in order with the messages; the writer thread also flushes at
        least every ``flush_interval_s``)."""
        self._queue.put((_FLUSH, 0, None))

    # -------------------------------------------------------------- writer thread

    def _run(self):
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self._flush_interval_s / 4)
            except queue.Empty:
                item = False
            if item is None:
                return
            if item:
                topic, log_time_ns, message = item
                if topic is _SUMMARY:
                    self._each("add_summary", message)
                elif topic is _FLUSH:
                    self._each("flush")
                    last_flush = time.monotonic()
                else:
                    self._write(topic, log_time_ns, message)
            if time.monotonic() - last_flush >= self._flush_interval_s:
                self._each("flush")   # MCAP closes its chunk; every file's buffer goes to the OS
                last_flush = time.monotonic()

    def _each(self, method: str, *args) -> None:
        for writer in self.writers:
            if writer not in self.errors:
                self._guarded(writer, getattr(writer, method), *args)

    def _guarded(self, writer, write, *args):
        """Run one write; an OSError (disk full, I/O error) stops all further writing to that file."""
        try:
            write(*args)
        except OSError as err:
            self.errors[writer] = err
            if self.write_error is None:
                self.write_error = (f"{writer.path}: cannot write the {format_name(writer.path)} log: "
                                    f"{err.strerror or err}; the part written is kept in {writer.temporary_path}")
        except Exception as err:   # a bug (a message that is not JSON, ...): stop, re-raised on close
            self.errors[writer] = err

    def _write(self, topic, log_time_ns, message):
        self._write_one(topic, log_time_ns, message)
        for view in list(self._views):
            try:
                derived = view(topic, log_time_ns, message)
            except Exception as err:  # a view must never stop the log: drop it and say so
                self._views.remove(view)
                text = f"{type(view).__name__} stopped: {type(err).__name__}: {err}"
                derived = [(EVENTS_TOPIC, log_time_ns, log_message(log_time_ns, WARNING, text))]
            for item in derived:
                self._write_one(*item)

    def _write_one(self, topic, log_time_ns, message):
        self._each("write", topic, log_time_ns, message)
        self.messages_written += 1
        for sink in self._sinks:
            try:
                sink(topic, log_time_ns, message)
            except Exception:  # a live viewer must never stop the log
                pass

    # -------------------------------------------------------------- end

    def close(self) -> str | None:
        """Write everything queued, finish each file and move it into place.

        Returns :attr:`write_error` (None if every file is complete at its path). After a write error
        nothing is raised: the part written of that file stays at its temporary path.
        """
        if self._closed:
            return self.write_error
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        self._each("finish")
        bug = None
        for writer in self.writers:
            err = self.errors.get(writer)
            if err is None:
                try:
                    replace_with(writer.temporary_path, writer.path)
                except InputError:
                    writer.abandon()
                    raise
            elif isinstance(err, OSError):
                writer.close_partial()
                with contextlib.suppress(OSError):
                    os.chmod(writer.temporary_path, default_file_mode())
            else:   # not an OS error: a bug; drop the partial file and say so
                writer.abandon()
                bug = bug or err
        if bug is not None:
            raise bug
        return self.write_error

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
