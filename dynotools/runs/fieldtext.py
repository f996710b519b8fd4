"""The channel fields of a batch of ``/dyno/setpoint`` or ``/dyno/feedback`` texts as one float array.

An export wants a few numbers of each message, not a dict per message: msgspec decodes the batch's JSON
array into structs that hold only the wanted fields (every other key is skipped unread), typed ``float``
or ``bool`` (a JSON integer reads as a float), and the numbers are gathered into a messages x fields
array by ``numpy.fromiter``, a field at a time. Every key in :data:`STRING_FIELDS` that a message has
must be a string, as the reader requires of every message.

Anything else (a message without one of the fields, a ``null``, ``NaN``, a string where a number belongs,
text that is not JSON) gives None, and the caller decodes the batch as JSON objects: the same values, or
the error that names the message, only slower.
"""

from __future__ import annotations

import functools
import operator
from dataclasses import dataclass

#: keys a message may carry that must be strings when present (they are matched against names and prefixes;
#: the reader checks every message for them)
STRING_FIELDS = ("phase", "direction", "message")


@dataclass
class FieldBlock:
    """``values[i, j]``: field ``fields[j]`` of message ``i`` of the batch (float64; a Boolean 0 or 1)."""

    fields: tuple
    values: object

    def __len__(self) -> int:
        return len(self.values)


@functools.lru_cache(maxsize=8)
def _decoder(fields: tuple):
    import msgspec

    spec = [(name, float | bool) for name in fields]
    spec += [(name, str, "") for name in STRING_FIELDS if name not in fields]
    return msgspec.json.Decoder(list[msgspec.defstruct("Fields", spec, gc=False)])


def decode_field_block(texts, fields: tuple) -> FieldBlock | None:
    """The ``fields`` of the JSON object texts ``texts`` (bytes each) as a :class:`FieldBlock`, or None
    when a text is not an object with every field a number or a Boolean."""
    import msgspec
    import numpy as np

    if not fields or not texts:
        return None
    try:
        items = _decoder(tuple(fields)).decode(b"[" + b",".join(texts) + b"]")
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    if len(items) != len(texts):
        return None
    values = np.empty((len(fields), len(items)))
    for row, name in zip(values, fields):
        row[:] = np.fromiter(map(operator.attrgetter(name), items), dtype=np.float64, count=len(items))
    return FieldBlock(tuple(fields), values.T)
