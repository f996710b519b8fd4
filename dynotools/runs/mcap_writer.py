"""The MCAP writer of a run (the recorder's default, crash-safe format), on foxglove-sdk's MCAP writer.

JSON messages with JSON schemas on the topics of :mod:`dynotools.runs.schema`; metadata ``dynotools``
and, at the end, ``dynotools.summary``; the attachments given (cycle CSV, profile, DBC). Chunks are
zstd-compressed, at most about ``chunk_size`` bytes before compression, and closed on every
:meth:`McapWriter.flush` (the recorder flushes at least every ``flush_interval_s``), so a killed run
loses at most the last chunk.

The file is written by foxglove-sdk's ``MCAPWriter`` (``foxglove.open_mcap``), which keeps the index
of each chunk (for the summary at the end of the file) in its own compact form: a long run's memory
grows by bytes per chunk, not by the Python objects of a writer in Python (BENCHMARKS.md, recorder
memory). The channel and schema records of a topic are written with its first message.
"""

from __future__ import annotations

import contextlib
import json
import os
import time

from ..fileio import temporary_beside
from .schema import DEFAULT_CHUNK_SIZE, LOGGED_TOPIC_SCHEMAS, METADATA_NAME, SUMMARY_METADATA_NAME, string_values


class _WatchedFile:
    """The file the SDK's writer writes through (``write``, ``seek``, ``tell``, ``flush``), keeping the
    first OS error it met: the SDK reports a failed write as its own error (or only logs it, from a
    message's write), the recorder needs the OSError (disk full, I/O error) to say what happened."""

    def __init__(self, path):
        self._file = open(path, "wb")
        self.error: OSError | None = None

    def _guard(self, method, *args):
        try:
            return method(*args)
        except OSError as err:
            self.error = self.error or err
            raise

    def write(self, data):
        if self.error is not None:      # nothing after a failed write: the file ends where it failed
            raise self.error
        return self._guard(self._file.write, data)

    def flush(self):
        return self._guard(self._file.flush)

    def seek(self, offset, whence=os.SEEK_SET):     # a seek writes what the file buffers
        return self._guard(self._file.seek, offset, whence)

    def tell(self):
        return self._guard(self._file.tell)

    def close(self):
        self._file.close()


class McapWriter:
    """One run's MCAP file, written to a temporary file beside ``path`` (the recorder renames it).

    The writer interface of :class:`dynotools.runs.Recorder`: :meth:`write`, :meth:`add_summary`,
    :meth:`flush`, :meth:`finish` (the file is complete), :meth:`close_partial` (keep what is written),
    :meth:`abandon` (remove it). Writing raises ``OSError`` when the disk refuses.
    """

    def __init__(self, path, metadata: dict, attachments=(), chunk_size: int = DEFAULT_CHUNK_SIZE):
        self.path = path
        self.temporary_path = temporary_beside(path)
        self._stream = _WatchedFile(self.temporary_path)
        self._writer = None
        try:
            self._start(metadata, attachments, chunk_size)
        except BaseException:
            self.abandon()
            raise

    def _start(self, metadata, attachments, chunk_size):
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._foxglove = foxglove
        self._context = foxglove.Context()     # this file's channels only (not the live view's)
        options = MCAPWriteOptions(compression=MCAPCompression.Zstd, profile="", chunk_size=int(chunk_size),
                                   disable_seeking=True)
        with self._sdk_errors():
            self._writer = foxglove.open_mcap(self._stream, context=self._context, writer_options=options)
            self._channels = {}
            self._writer.write_metadata(METADATA_NAME, string_values(metadata))
            now = time.time_ns()
            for name, media_type, data in attachments:
                self._writer.attach(log_time=now, create_time=now, name=name, media_type=media_type,
                                    data=bytes(data))
            self._writer.flush()   # also flushes the file: a disk that is already full is refused here

    @contextlib.contextmanager
    def _sdk_errors(self):
        """An error of the SDK's writer that an OS error caused is that OSError."""
        try:
            yield
        except RuntimeError:
            if self._stream.error is not None:
                raise self._stream.error from None
            raise

    def _channel(self, topic):
        schema = LOGGED_TOPIC_SCHEMAS[topic]
        sdk = self._foxglove
        channel = sdk.Channel(topic, message_encoding="json", context=self._context,
                              schema=sdk.Schema(name=schema["title"], encoding="jsonschema",
                                                data=json.dumps(schema).encode()))
        self._channels[topic] = channel
        return channel

    def write(self, topic: str, log_time_ns: int, message: dict) -> None:
        if self._stream.error is not None:
            raise self._stream.error
        channel = self._channels.get(topic) or self._channel(topic)
        channel.log(json.dumps(message, separators=(",", ":")).encode(), log_time=int(log_time_ns))
        if self._stream.error is not None:     # a chunk written by this message failed
            raise self._stream.error

    def add_summary(self, summary: dict) -> None:
        with self._sdk_errors():
            self._writer.write_metadata(SUMMARY_METADATA_NAME, string_values(summary))

    def flush(self) -> None:
        """Close the current chunk and hand the file's buffer to the OS."""
        with self._sdk_errors():
            self._writer.flush()

    def finish(self) -> None:
        with self._sdk_errors():
            self._writer.close()
        self._close_channels()
        self._stream.close()

    def _close_channels(self):
        for channel in getattr(self, "_channels", {}).values():
            with contextlib.suppress(Exception):
                channel.close()

    def close_partial(self) -> None:
        if self._stream.error is None:        # stop here: no summary is written after what is there
            self._stream.error = OSError("the log was closed before its end")
        if self._writer is not None:
            with contextlib.suppress(Exception):   # its end cannot be written: the file keeps its chunks
                self._writer.close()
        self._close_channels()
        with contextlib.suppress(OSError):   # what is still buffered may not fit either
            self._stream.close()

    def abandon(self) -> None:
        self.close_partial()
        with contextlib.suppress(OSError):
            os.unlink(self.temporary_path)
