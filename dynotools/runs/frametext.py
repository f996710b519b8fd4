"""The ``/can/frames`` messages of a log read as arrays, without a JSON object per frame.

The recorder writes every frame with one key order and no spaces (:func:`dynotools.runs.schema.frame_message`
through the MCAP writer's compact JSON)::

    {"direction":"tx","id":256,"is_extended_id":false,"dlc":8,"data":"TCAAAAAAAAA="}

:func:`parse_frame_texts` reads texts of that layout with numpy, many at once: their bytes are grouped by
layout (widths of the id, the extended flag, the dlc and the data), each group is compared with its
template in one operation and its numbers and base64 data are decoded as columns. A text that does not
match (another writer's spacing or key order, an id too long for 29 bits, data that is not plain base64)
is left to the caller, which parses it as JSON: a log from another writer reads the same, only slower.
"""

from __future__ import annotations

import base64
import functools
from dataclasses import dataclass

import numpy as np

FLAG_RX, FLAG_EXTENDED = 1, 2
#: the most data bytes of a classic CAN frame: a frame with more is a CAN FD frame
CLASSIC_MAX_BYTES = 8

_ALPHABET = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"

#: the constant pieces of a frame's text, around its direction, id, extended flag, dlc and data
_PIECES = (b'{"direction":"', b'","id":', b',"is_extended_id":', b',"dlc":', b',"data":"', b'"}')
_DIRECTION_AT = len(_PIECES[0])                         # 14: "tx" or "rx"
_ID_AT = _DIRECTION_AT + 2 + len(_PIECES[1])            # 23
#: the bytes of a text besides its id, extended flag, dlc and data
_FIXED = sum(map(len, _PIECES)) + 2
#: the shortest text: one-digit id and dlc, "true", no data
_SHORTEST = _FIXED + 1 + 4 + 1
_MAX_ID_DIGITS = 9          # 29-bit ids have at most 9 digits
_MAX_DLC_DIGITS = 2
_MAX_DATA_BYTES = 64        # CAN FD
_EXTENDED_WIDTH = {ord("t"): 4, ord("f"): 5}


@dataclass
class FrameArrays:
    """Frames as columns, one entry per frame in the order given: ``log_times_ns`` (int64), ``ids``
    (uint32), ``flags`` (uint8: bit 0 rx, bit 1 extended id), ``lengths`` (data bytes, uint8) and
    ``data`` (every frame's bytes one after the other)."""

    log_times_ns: np.ndarray
    ids: np.ndarray
    flags: np.ndarray
    lengths: np.ndarray
    data: bytes

    def __len__(self) -> int:
        return len(self.ids)


@functools.lru_cache(maxsize=1)
def base64_table():
    """Character code -> 6-bit value (``=`` 0, anything else 255)."""
    table = np.full(256, 255, dtype=np.uint8)
    table[np.frombuffer(_ALPHABET, dtype=np.uint8)] = np.arange(64, dtype=np.uint8)
    table[ord("=")] = 0
    return table


def decode_base64_block(chars):
    """The bytes of rows of base64 characters of one width (``chars``: uint8 array, rows x width, width a
    multiple of 4): (rows x width/4*3 uint8 array, padding count per row, valid per row: False when a
    character is not base64 or ``=`` is anywhere but at the row's end, one or two)."""
    rows, width = chars.shape
    if width == 0:
        return np.zeros((rows, 0), dtype=np.uint8), np.zeros(rows, dtype=np.int64), np.ones(rows, dtype=bool)
    values = base64_table()[chars]
    padding = chars == ord("=")
    pad = padding[:, -2:].sum(axis=1)
    expected = np.zeros_like(padding)
    expected[:, -1] = pad >= 1
    expected[:, -2] = pad == 2
    valid = (values != 255).all(axis=1) & (padding == expected).all(axis=1)
    quads = values.reshape(rows, width // 4, 4).astype(np.uint32)
    triple = (quads[..., 0] << 18) | (quads[..., 1] << 12) | (quads[..., 2] << 6) | quads[..., 3]
    out = np.stack([triple >> 16, (triple >> 8) & 255, triple & 255], axis=-1).astype(np.uint8)
    return out.reshape(rows, -1), pad, valid


def decode_base64_texts(texts):
    """The bytes of base64 strings of one length and padding (the frames of a run are mostly 8 bytes
    each), decoded together with numpy; None when their lengths or padding differ or a character is not
    base64 (the caller then decodes them one by one)."""
    if len(texts) < 16:         # a few: one by one is quicker than setting up the arrays
        return None
    width = len(texts[0])
    if width % 4 or set(map(len, texts)) != {width}:
        return None
    try:
        chars = np.frombuffer("".join(texts).encode("ascii"), dtype=np.uint8).reshape(len(texts), width)
    except UnicodeEncodeError:
        return None
    block, pad, valid = decode_base64_block(chars)
    if not valid.all() or (pad != pad[0]).any():
        return None
    return block[:, :block.shape[1] - int(pad[0])].tobytes()


def _digit_run(block, at, most: int):
    """The number of decimal digits in each row of ``block`` from its column ``at`` (one per row; at
    most ``most``, the window stays inside the row: the texts are long enough)."""
    window = np.take_along_axis(block, at[:, None] + np.arange(most + 1), axis=1)
    digits = (window >= ord("0")) & (window <= ord("9"))
    return np.where(digits.all(axis=1), most + 1, digits.argmin(axis=1))


def _number(block, start: int, width: int):
    """(the decimal numbers in columns ``start``..``start + width`` of ``block``, per row: they are all
    digits without a leading zero, as JSON writes a number)."""
    digits = block[:, start:start + width].astype(np.int64) - ord("0")
    ok = ((digits >= 0) & (digits <= 9)).all(axis=1)
    if width > 1:
        ok &= digits[:, 0] != 0
    return digits @ (10 ** np.arange(width - 1, -1, -1, dtype=np.int64)), ok


@functools.lru_cache(maxsize=64)
def _template(id_digits: int, extended_width: int, dlc_digits: int, data_chars: int):
    """(bytes of a text of this layout with its direction, id, dlc and data as placeholders, mask of its
    constant positions: the pieces and the extended flag)."""
    parts = ((b"tx", False), (b"0" * id_digits, False), (b"true" if extended_width == 4 else b"false", True),
             (b"0" * dlc_digits, False), (b"A" * data_chars, False))
    text, mask = bytearray(_PIECES[0]), [True] * len(_PIECES[0])
    for (value, fixed), piece in zip(parts, _PIECES[1:]):
        text += value + piece
        mask += [fixed] * len(value) + [True] * len(piece)
    return np.frombuffer(bytes(text), dtype=np.uint8), np.array(mask)


def parse_frame_texts(raw, starts, sizes):
    """Parse the frame texts of ``sizes`` bytes at ``starts`` in ``raw`` (a uint8 array) written in the
    recorder's layout. Returns ``(parsed, ids, flags, lengths, data)``: ``parsed`` a bool array (False:
    the text is not in that layout, left to a JSON parser), and for the parsed texts (in the order given)
    their ids, flags, data lengths and a rows x 64 array of their data bytes (zero after each length).

    The texts of one length are copied out as the rows of one array (rows of a sliding window view of
    ``raw``: a copy per row, not per byte)."""
    n = len(starts)
    parsed = np.zeros(n, dtype=bool)
    ids = np.zeros(n, dtype=np.uint32)
    flags = np.zeros(n, dtype=np.uint8)
    lengths = np.zeros(n, dtype=np.uint8)
    data = np.zeros((n, _MAX_DATA_BYTES), dtype=np.uint8)
    groups = [int(sizes[0])] if n and (sizes == sizes[0]).all() else np.unique(sizes).tolist()
    outputs = (parsed, ids, flags, lengths, data)
    for size in groups:
        if size < _SHORTEST or size > raw.size:
            continue
        rows = np.arange(n) if len(groups) == 1 else np.flatnonzero(sizes == size)
        block = np.lib.stride_tricks.sliding_window_view(raw, size)[starts[rows]]
        _parse_size(block, rows, outputs)
    return outputs


def _parse_size(block, rows, outputs) -> None:
    """Parse the texts of one length (``block``: rows x length, positions ``rows`` of the outputs): all
    of them in the layout of the first (a run's frames mostly share one), the rest by their own."""
    first = _layouts(block[:1])
    if first[0].all():
        _parse_layout(block, rows, tuple(int(w[0]) for w in first[1:]), outputs)
        left = ~outputs[0][rows]
        if not left.any():
            return
        block, rows = block[left], rows[left]
    usable, id_digits, extended_width, dlc_digits = _layouts(block)
    # one number per layout: the widths of id, extended flag and dlc are below 16
    layout = ((id_digits * 16 + extended_width) * 16 + dlc_digits)[usable]
    for kind in np.unique(layout).tolist():
        which = usable.copy()
        which[usable] = layout == kind
        _parse_layout(block[which], rows[which], (kind >> 8, (kind >> 4) & 15, kind & 15), outputs)


def _layouts(block):
    """(usable, id digits, extended flag width, dlc digits) of each row of ``block`` (texts of one
    length): where its pieces would be if it is in the recorder's layout."""
    size = block.shape[1]
    id_digits = _digit_run(block, np.full(len(block), _ID_AT), _MAX_ID_DIGITS)
    extended_at = _ID_AT + id_digits + len(_PIECES[2])
    extended_width = _EXTENDED_WIDTH_OF[np.take_along_axis(block, extended_at[:, None], axis=1)[:, 0]]
    dlc_digits = _digit_run(block, np.minimum(extended_at + extended_width + len(_PIECES[3]), size - 3),
                            _MAX_DLC_DIGITS)
    data_chars = size - _FIXED - id_digits - extended_width - dlc_digits
    usable = ((id_digits >= 1) & (id_digits <= _MAX_ID_DIGITS) & (extended_width > 0) & (dlc_digits >= 1)
              & (dlc_digits <= _MAX_DLC_DIGITS) & (data_chars >= 0) & (data_chars % 4 == 0))
    return usable, id_digits, extended_width, dlc_digits


_EXTENDED_WIDTH_OF = np.zeros(256, dtype=np.int64)
for _code, _width in _EXTENDED_WIDTH.items():
    _EXTENDED_WIDTH_OF[_code] = _width


def _parse_layout(block, rows, layout, outputs) -> None:
    """Parse the texts of one layout (``block``: rows x length, positions ``rows`` of the outputs); the
    rows that do not match it stay unparsed."""
    parsed, ids, flags, lengths, data = outputs
    id_digits, extended_width, dlc_digits = layout
    data_chars = block.shape[1] - _FIXED - id_digits - extended_width - dlc_digits
    template, constant = _template(id_digits, extended_width, dlc_digits, data_chars)
    direction = block[:, _DIRECTION_AT:_DIRECTION_AT + 2]
    rx = (direction[:, 0] == ord("r")) & (direction[:, 1] == ord("x"))
    tx = (direction[:, 0] == ord("t")) & (direction[:, 1] == ord("x"))
    good = (block[:, constant] == template[constant]).all(axis=1) & (rx | tx)
    id_values, id_ok = _number(block, _ID_AT, id_digits)
    dlc_at = _ID_AT + id_digits + len(_PIECES[2]) + extended_width + len(_PIECES[3])
    data_at = dlc_at + dlc_digits + len(_PIECES[4])
    chunk, pad, valid = decode_base64_block(block[:, data_at:data_at + data_chars])
    size = chunk.shape[1] - pad
    good &= id_ok & _number(block, dlc_at, dlc_digits)[1] & valid & (id_values < 2 ** 32) & (size <= _MAX_DATA_BYTES)
    rows, chunk, size = rows[good], chunk[good], size[good]
    parsed[rows] = True
    ids[rows] = id_values[good]
    flags[rows] = rx[good] * FLAG_RX | (FLAG_EXTENDED if extended_width == 4 else 0)
    lengths[rows] = size
    width = min(chunk.shape[1], _MAX_DATA_BYTES)
    data[rows, :width] = chunk[:, :width] * (np.arange(width) < size[:, None])


def frame_arrays(log_times_ns, parsed, ids, flags, lengths, data, fallback) -> FrameArrays:
    """The :class:`FrameArrays` of texts parsed by :func:`parse_frame_texts`, those it left (``parsed``
    False) taken from ``fallback``: their decoded JSON objects, in order."""
    lengths = lengths.astype(np.int64)
    if not parsed.all():
        missing = np.flatnonzero(~parsed)
        chunks = [base64.b64decode(m.get("data", "")) for m in fallback]
        ids[missing] = [int(m.get("id", 0)) for m in fallback]
        flags[missing] = [(m.get("direction") == "rx") | (bool(m.get("is_extended_id")) << 1) for m in fallback]
        lengths[missing] = [len(c) for c in chunks]
        longest = int(lengths.max())
        if longest > data.shape[1]:          # longer than CAN FD (not a dynotools log's frame)
            data = np.pad(data, ((0, 0), (0, longest - data.shape[1])))
        for i, c in zip(missing.tolist(), chunks):
            data[i, :len(c)] = np.frombuffer(c, dtype=np.uint8)
    if len(lengths) and (lengths == lengths[0]).all():
        joined = data[:, :int(lengths[0])].tobytes()
    else:
        joined = data[np.arange(data.shape[1]) < lengths[:, None]].tobytes()
    return FrameArrays(np.asarray(log_times_ns, dtype=np.int64), ids, flags, lengths, joined)
