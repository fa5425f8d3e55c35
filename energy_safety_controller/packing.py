"""Compact pickling for the records the robot process sends every period (records.Period,
records.ContactState): their float vectors travel as one bytes object instead of one pickled
ndarray each (numpy's reduce costs a few µs per array). Exact: the float64 bytes are kept."""
from __future__ import annotations

import numpy as np


def pack_vectors(vectors) -> tuple[bytes, tuple]:
    """Vectors (1-D float arrays, or None) as (bytes, lengths); a None has length -1."""
    lengths = tuple(-1 if v is None else len(v) for v in vectors)
    return b"".join([np.asarray(v, np.float64).tobytes() for v in vectors if v is not None]), lengths


def unpack_vectors(data: bytes, lengths: tuple) -> list:
    """pack_vectors' inverse: writable float64 arrays, None where a vector was None."""
    flat = np.frombuffer(data, np.float64).copy()
    out, at = [], 0
    for n in lengths:
        if n < 0:
            out.append(None)
        else:
            out.append(flat[at:at + n])
            at += n
    return out
