"""Parquet export (pyarrow): typed columns with units, the session's metadata in the schema, streamed by row groups.

Columns: ``index`` (int64), ``t`` (float64, s), the 18 stored channels and
the 6 clinical angles (float32; :mod:`app.export.table`). Every field carries
``unit`` and ``description`` in its field metadata; the schema metadata holds
``rehab.session`` (JSON: patient code, prescription, controller, plant,
sample rate, software version, ... — :meth:`SessionRecord.metadata`),
``rehab.summary`` and ``rehab.events`` (JSON). Non-finite values are stored
as the IEEE values they are (NaN, +inf, -inf), never as nulls. Compression:
zstd. A row group is written (and sent) every :data:`ROW_GROUP` rows, so the
memory held is one row group, whatever the session's length.
"""

from __future__ import annotations

import json
from typing import Iterator

import numpy as np

from app.export import table
from app.export.record import Block, SessionRecord

#: Rows per row group (about 7 MB of column data before compression).
ROW_GROUP = 65536


def schema(record: SessionRecord):  # -> pyarrow.Schema
    """The Arrow schema of a session's table, with units and the session's metadata."""
    import pyarrow as pa

    def field(name: str, typ) -> "pa.Field":
        return pa.field(
            name, typ, nullable=False, metadata={"unit": table.unit(name), "description": table.description(name)}
        )

    fields = [field("index", pa.int64()), field("t", pa.float64())]
    fields += [field(c, pa.float32()) for c in table.VALUE_COLUMNS]
    meta = {
        "rehab.session": json.dumps(record.metadata(), default=str),
        "rehab.summary": json.dumps(record.summary, default=str),
        "rehab.events": json.dumps(record.events, default=str),
    }
    return pa.schema(fields, metadata=meta)


def _batch(sch, block: Block):
    import pyarrow as pa

    vals = table.values(block)
    cols = [pa.array(block.index.astype(np.int64)), pa.array(block.t)] + [
        pa.array(vals[:, k]) for k in range(vals.shape[1])
    ]
    return pa.RecordBatch.from_arrays(cols, schema=sch)


class _Pipe:
    """A write-only file that hands what was written to the caller in pieces."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.pos = 0
        self.closed = False

    def write(self, data) -> int:
        b = bytes(data)
        self.parts.append(b)
        self.pos += len(b)
        return len(b)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True

    def take(self) -> bytes:
        out = b"".join(self.parts)
        self.parts = []
        return out


def stream(record: SessionRecord, decimate: int = 1, row_group: int = ROW_GROUP) -> Iterator[bytes]:
    """The session as a Parquet file, in pieces (one per row group, then the footer)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sch = schema(record)
    pipe = _Pipe()
    writer = pq.ParquetWriter(pa.PythonFile(pipe, mode="w"), sch, compression="zstd")
    for block in record.batches(row_group, decimate):
        writer.write_batch(_batch(sch, block), row_group_size=block.t.size)
        yield pipe.take()
    writer.close()
    yield pipe.take()
