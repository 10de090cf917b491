"""Reading a manifest for a bulk load: chunks cut at line ends, what COPY can take, lines
read again by number.

Everything here looks at bytes with single-byte searches (memchr speed) or numpy, so a
10M-row file costs Python a few seconds, not a few microseconds per row.
"""

import bisect
import csv
import io
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from geolocate.errors import ConfigError
from geolocate.ingest.sources import (
    BadRow,
    Item,
    ManifestLayout,
    Tally,
    manifest_layout,
    manifest_row,
    not_utf8,
)
from geolocate.ingest.sources import manifest_rows as parsed_rows

CHUNK_BYTES = 16 << 20  # per COPY: a chunk PostgreSQL refuses is read in Python alone


@dataclass(frozen=True)
class Chunk:
    offset: int
    data: bytes
    first_line: int


@dataclass(frozen=True)
class Span:
    """Where a staged chunk lies in the file (its lines are read again from there)."""

    offset: int
    size: int
    first_line: int


@dataclass(frozen=True)
class Look:
    """What a look at a chunk's bytes tells."""

    quoted: bool  # a '"': csv must read from here on (a quoted field may span lines)
    copyable: bool  # PostgreSQL's CSV parser reads these lines as Python's csv does
    n_lines: int


def header(
    handle: BinaryIO,
    manifest: Path,
    allow_outside: bool,
    role: str | None,
    tally: Tally | None = None,
) -> tuple[ManifestLayout, int]:
    """The manifest's layout and where its body starts."""
    first = handle.readline()
    try:
        text = first.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ConfigError(f"{manifest}: the header is not UTF-8 text") from None
    fields = next(csv.reader([text]), [])
    return manifest_layout(manifest, fields, allow_outside, role, tally), len(first)


def chunks(handle: BinaryIO, offset: int, first_line: int, size: int) -> Iterator[Chunk]:
    """The file from ``offset`` in pieces of about ``size`` bytes that end at a line end."""
    handle.seek(offset)
    carry = b""
    while True:
        block = handle.read(size)
        data = carry + block
        if not block:  # the end: what is left, even without a final newline
            if data:
                yield Chunk(offset, data, first_line)
            return
        cut = data.rfind(b"\n") + 1
        if cut == 0:  # one line longer than a chunk: read on
            carry = data
            continue
        yield Chunk(offset, data[:cut], first_line)
        offset += cut
        first_line += data.count(b"\n", 0, cut)
        carry = data[cut:]


def look(data: bytes) -> Look:
    """Quotes, and what only one of the two parsers accepts: "\\." ends COPY data, a hex
    number is read by PostgreSQL only, a lone CR ends a line for Python only, NUL."""
    copyable = not (
        b"\x00" in data
        or (b"\\" in data and b"\\." in data)
        or (b"x" in data and b"0x" in data)
        or (b"X" in data and b"0X" in data)
        or (b"\r" in data and data.count(b"\r") != data.count(b"\r\n"))
    )
    n_lines = data.count(b"\n") + (not data.endswith(b"\n"))
    return Look(b'"' in data, copyable, n_lines)


def names_beside(layout: ManifestLayout) -> set[bytes]:
    """Names in the manifest's folder: a row can have a photo on disk only under one."""
    try:
        return {os.fsencode(n) for n in os.listdir(layout.base)}
    except OSError:
        return set()


def starts_with_any(data: bytes, names: set[bytes]) -> bool:
    """Whether a line starts with one of ``names`` followed by '/' or ','."""
    if len(names) > 64:
        return True
    arr = np.frombuffer(data, np.uint8)
    starts = np.concatenate([[0], np.flatnonzero(arr == 10) + 1])
    for name in names:
        at = starts[starts + len(name) < len(arr)]
        for k, byte in enumerate(name):
            at = at[arr[at + k] == byte]
        after = arr[at + len(name)]
        if ((after == ord("/")) | (after == ord(","))).any():
            return True
    return False


def chunk_rows(layout: ManifestLayout, chunk: Chunk) -> Iterator[Item | BadRow]:
    """A chunk's rows, read by Python's csv."""
    try:
        text = chunk.data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = chunk.first_line + chunk.data.count(b"\n", 0, exc.start)
        raise ConfigError(
            f"{layout.manifest}:{line}: not UTF-8 text (save the manifest as UTF-8)"
        ) from None
    return parsed_rows(layout, io.StringIO(text, newline=""), chunk.first_line)


def rest_rows(layout: ManifestLayout, handle: BinaryIO, chunk: Chunk) -> Iterator[Item | BadRow]:
    """The rows from ``chunk`` to the end of the file, read by Python's csv."""
    handle.seek(chunk.offset)
    text = io.TextIOWrapper(handle, encoding="utf-8", newline="")
    try:
        yield from parsed_rows(layout, text, chunk.first_line)
    except UnicodeDecodeError:
        raise not_utf8(layout.manifest) from None
    finally:
        text.detach()


def reread(layout: ManifestLayout, spans: list[Span], lines: list[int]) -> Iterator[Item | BadRow]:
    """Staged lines read again from the file (their exact text, for exact messages)."""
    starts = [s.first_line for s in spans]
    by_span: dict[int, list[int]] = {}
    for line in lines:
        by_span.setdefault(bisect.bisect_right(starts, line) - 1, []).append(line)
    with open(layout.manifest, "rb") as handle:
        for k, wanted in by_span.items():
            span = spans[k]
            handle.seek(span.offset)
            text = handle.read(span.size).decode("utf-8").split("\n")
            for line in wanted:
                fields = next(csv.reader([text[line - span.first_line].rstrip("\r")]))
                row = dict(zip(layout.header, fields, strict=True))
                found = manifest_row(layout, row, line)
                if found is not None:
                    yield found
