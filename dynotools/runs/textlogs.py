"""The frames of an export as ASC, TRC and candump text, formatted many lines at a time.

python-can's ``ASCWriter``, ``TRCWriter`` and ``CanutilsLogWriter`` format one ``can.Message`` per call
(with the ``can.Message`` made first, some 10 us a frame for TRC). An export has every frame at hand, so
:func:`write_text_log` lets the writer write its header, the first frame and its end, and formats the
frames between in blocks here, in the writer's own line layout:

- ASC (``ASCWriter.FORMAT_EVENT`` around ``ASCWriter.FORMAT_MESSAGE``): the time in s since the first
  frame, then channel, id (hex, ``x`` for a 29-bit id), direction, ``d`` and the DLC, the data bytes;
- TRC 2.1 (``TRCWriter.FORMAT_MESSAGE``): message number from 0, the time in ms since the first frame,
  ``DT``, channel, id (4 or 7 hex digits), direction, ``-``, DLC, the data bytes; CR LF line ends (the
  writer's file translates them);
- candump ``-L`` (``CanutilsLogWriter``): ``(time s since the epoch) can0 ID#DATA`` and ``R`` or ``T``.

The numbers are formatted by Python's own ``%`` formatting (the same correctly rounded digits as
``str.format``), over the same float arithmetic as the writers do, and the lines are written through the
writer's file. ``tests/test_exports.py`` checks that a file equals python-can's writing of the same
frames one by one, byte for byte. Classic CAN data frames only (the exports of a dynotools log): with a
CAN FD frame the caller leaves the whole file to the writer, frame by frame.
"""

from __future__ import annotations

import itertools

import numpy as np

#: frames formatted per block (bounds the text held in memory: some 4 MB)
BLOCK_FRAMES = 65536
CHANNEL = 1         # the writers' default for a frame of channel 0 (ASC, TRC number channels from 1)


def _fixed_parts(frames, part: slice, part_of_key):
    """The text of each frame of ``part`` that depends only on its id, id width, direction and length
    (one formatting per distinct combination): a list, one string per frame."""
    keys = (frames.ids[part].astype(np.int64) | frames.extended[part].astype(np.int64) << 32
            | frames.rx[part].astype(np.int64) << 33 | frames.lengths[part].astype(np.int64) << 34)
    unique, inverse = np.unique(keys, return_inverse=True)
    table = [part_of_key(int(k) & 0xFFFFFFFF, bool(k >> 32 & 1), bool(k >> 33 & 1), int(k >> 34))
             for k in unique.tolist()]
    return list(map(table.__getitem__, inverse.ravel().tolist()))


def _asc_part(ident: int, extended: bool, rx: bool, length: int) -> str:
    arb_id = f"{ident:X}x" if extended else f"{ident:X}"
    return f"{CHANNEL}  {arb_id:<15} {'Rx' if rx else 'Tx':<4} d {length:x} "


def _trc_part(ident: int, extended: bool, rx: bool, length: int) -> str:
    arb_id = f"{ident:07X}" if extended else f"{ident:04X}"
    return f"DT {CHANNEL:>2} {arb_id:>8} {'Rx' if rx else 'Tx':>2} -  {length:<4} "


def _candump_part(ident: int, extended: bool, rx: bool, length: int) -> str:
    return f"can0 {ident:08X}#" if extended else f"can0 {ident:03X}#"


def _hex(datas, sep: str) -> list:
    """The data of each frame as upper-case hex pairs joined by ``sep``."""
    if sep:
        return [d.hex(sep).upper() for d in datas]
    return [d.hex().upper() for d in datas]


def asc_block(frames, start: int, stop: int, first_s: float) -> str:
    """ASC lines of frames ``start``..``stop``; ``first_s``: the first frame's timestamp."""
    part = slice(start, stop)
    times = (frames.timestamps_s[part] - first_s).tolist()
    rows = zip(times, _fixed_parts(frames, part, _asc_part), _hex(frames.datas[part], " "))
    return ("% 9.6f %s%s\n" * len(times)) % tuple(itertools.chain.from_iterable(rows))


def trc_block(frames, start: int, stop: int, first_s: float) -> str:
    """TRC 2.1 lines of frames ``start``..``stop`` (numbered from ``start``)."""
    part = slice(start, stop)
    times = ((frames.timestamps_s[part] - first_s) * 1000).tolist()
    rows = zip(range(start, start + len(times)), times, _fixed_parts(frames, part, _trc_part),
               _hex(frames.datas[part], " "))
    return ("%7d %13.3f %s%s\n" * len(times)) % tuple(itertools.chain.from_iterable(rows))


def candump_block(frames, start: int, stop: int, first_s: float) -> str:
    """candump -L lines of frames ``start``..``stop`` (absolute timestamps)."""
    part = slice(start, stop)
    times = frames.timestamps_s[part].tolist()
    ends = [" R\n" if rx else " T\n" for rx in frames.rx[part].tolist()]
    rows = zip(times, _fixed_parts(frames, part, _candump_part), _hex(frames.datas[part], ""), ends)
    return ("(%f) %s%s%s" * len(times)) % tuple(itertools.chain.from_iterable(rows))


#: the block formatter of each text format
BLOCKS = {".asc": asc_block, ".trc": trc_block, ".log": candump_block}


def write_text_log(writer, frames, block) -> None:
    """Write ``frames`` (:class:`~dynotools.runs.columns.SortedFrames`, at least one, classic CAN, in time
    order) with python-can's text ``writer``: the first frame through the writer (its header), the others
    formatted by ``block`` (one of :data:`BLOCKS`, the writer's format) through its file."""
    n = len(frames)
    writer.on_message_received(next(frames.messages(0, 1)))
    first_s = float(frames.timestamps_s[0])
    for start in range(1, n, BLOCK_FRAMES):
        writer.file.write(block(frames, start, min(start + BLOCK_FRAMES, n), first_s))
