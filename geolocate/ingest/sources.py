"""What to ingest: photos found in folders, or rows of a manifest CSV.

A manifest is ``path,lat,lon[,heading,alt_m,role,...]`` with a header; paths are relative to
the manifest's folder. A manifest with a ``role`` column (``db`` or ``query``, as
``geolocate synth city`` and the shared sets write them) gives only its ``db`` rows unless
another role (or ``all``) is asked for: the query photos must not be in the database they
are tested against. The rows left out are counted by role (:class:`Tally`).

A path that leads outside the manifest's folder (``..``, absolute) is refused unless
``allow_outside`` is set, so a manifest from elsewhere cannot make the tool read arbitrary
files.

A file name that is not UTF-8 text (a Latin-1 byte, say) cannot be stored in the catalogue's
text columns: it is refused as one failure, shown with its bytes escaped (``\\xe9``), and the
rest of the folder lands. A manifest that is not UTF-8 text is one error naming its line.
"""

import codecs
import csv
import math
import os
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from geolocate.errors import ConfigError, InvalidOption, RejectedItem
from geolocate.ingest.exif import check_position

IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".tif", ".tiff"})
REQUIRED_COLUMNS = ("path", "lat", "lon")
ALL_ROLES = "all"  # every row, whatever its role
DEFAULT_ROLE = "db"  # a manifest with a role column gives these rows unless told otherwise


@dataclass(frozen=True)
class Item:
    """One photo to ingest; lat/lon set when a manifest gives them (they win over EXIF)."""

    path: str  # absolute; a str, not a Path: manifests can hold millions of rows
    lat: float | None = None
    lon: float | None = None
    heading_deg: float | None = None
    alt_m: float | None = None


@dataclass(frozen=True)
class BadRow:
    """A manifest row or path that cannot become an item."""

    path: str
    error: RejectedItem


@dataclass
class Tally:
    """The manifest rows a scan left out because of their role."""

    role: str | None = None  # the role taken, None when no manifest was filtered
    skipped: Counter[str] = field(default_factory=Counter)  # role value -> rows left out

    @property
    def n_skipped(self) -> int:
        return sum(self.skipped.values())


def wanted_role(role: str | None, has_role_column: bool, manifest: Path) -> str | None:
    """The role whose rows a manifest gives (None: every row).

    ``role`` None means the default: ``db`` rows when the manifest has a role column.
    """
    if role is None:
        return DEFAULT_ROLE if has_role_column else None
    if role == ALL_ROLES:
        return None
    if not has_role_column:
        raise InvalidOption(
            "role", role, f"is given but {manifest} has no role column (leave it out, or all)"
        )
    return role


def scan(
    sources: list[Path],
    *,
    allow_outside: bool = False,
    role: str | None = None,
    tally: Tally | None = None,
) -> Iterator[Item | BadRow]:
    """Items of every source, streamed in a deterministic order; the manifest rows left
    out for their role are counted in ``tally``.

    A path listed twice is not filtered here (that would hold every path in memory); the
    catalogue's uniqueness makes the second one "already present".
    """
    tally = tally if tally is not None else Tally()
    for source in sources:
        if source.is_dir():
            yield from _folder(source)
        elif source.is_file() and source.suffix.lower() == ".csv":
            yield from _manifest(source, allow_outside, role, tally)
        elif source.is_file() and source.suffix.lower() in IMAGE_SUFFIXES:
            yield _item(str(source.resolve()))
        else:
            check_sources([source])


def check_sources(sources: list[Path]) -> None:
    """ConfigError naming the first source that is no folder, photo or manifest."""
    for source in sources:
        suffix = source.suffix.lower()
        if not (source.is_dir() or (source.is_file() and suffix in {".csv", *IMAGE_SUFFIXES})):
            raise ConfigError(
                f"{source}: not a folder, a photo or a manifest .csv — give folders of "
                "geotagged photos or a CSV with columns path,lat,lon"
            )


def shown(path: str) -> str:
    """A path as UTF-8 text: bytes that are not UTF-8 (surrogate-escaped by the OS layer)
    written as ``\\xNN``, so the path can be printed and stored."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def is_text(path: str) -> bool:
    """Whether a path is UTF-8 text (the OS layer gives other bytes as lone surrogates)."""
    try:
        path.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _item(path: str) -> Item | BadRow:
    """The photo at ``path``, or a bad row when its name is not UTF-8 text."""
    if not is_text(path):
        name = shown(path)
        return BadRow(
            name,
            RejectedItem(
                "file-name",
                f"{name}: the file name is not UTF-8 text; rename it (e.g. with "
                "convmv -f latin1 -t utf8) and ingest again",
            ),
        )
    return Item(path=path)


def _folder(root: Path) -> Iterator[Item | BadRow]:
    # The folder is resolved, the files are not: a broken link is reported by its own name.
    for dirpath, dirnames, filenames in os.walk(root.resolve()):
        dirnames.sort()
        for name in sorted(filenames):
            if Path(name).suffix.lower() in IMAGE_SUFFIXES:
                yield _item(os.path.join(dirpath, name))


def manifest_number(row: dict[str, str], column: str, line: int, manifest: Path) -> float | None:
    """A finite number from a manifest cell; None when empty; RejectedItem naming the line."""
    raw = (row.get(column) or "").strip()
    if raw == "":
        return None
    try:
        value = float(raw)
    except ValueError:
        raise RejectedItem(
            "manifest", f"{manifest}:{line}: {column} {raw!r} is not a number"
        ) from None
    if not math.isfinite(value):
        raise RejectedItem("manifest", f"{manifest}:{line}: {column} {raw!r} is not finite")
    return value


@dataclass
class ManifestLayout:
    """What a manifest's header says, and how its rows are checked."""

    manifest: Path
    header: list[str]
    base: str  # the manifest's folder, resolved
    allow_outside: bool
    role: str | None  # the role whose rows it gives (None: every row)
    tally: Tally = field(default_factory=lambda: Tally())

    @property
    def base_prefix(self) -> str:
        return self.base.rstrip(os.sep) + os.sep


def manifest_layout(
    manifest: Path,
    header: Sequence[str] | None,
    allow_outside: bool,
    role: str | None,
    tally: "Tally | None" = None,
) -> ManifestLayout:
    """Check a manifest's header (its fields, stripped); ConfigError naming what is missing.

    ``role`` None is the default: the ``db`` rows of a manifest with a role column."""
    header = [c.strip() for c in header or []]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise ConfigError(
            f"{manifest}: header lacks column(s) {', '.join(missing)}: "
            "expected path,lat,lon[,heading,alt_m]"
        )
    wanted = wanted_role(role, "role" in header, manifest)
    tally = tally if tally is not None else Tally()
    if wanted is not None:
        tally.role = wanted
    base = str(manifest.parent.resolve())
    if not is_text(base):
        raise ConfigError(
            f"{shown(base)}: the manifest's folder name is not UTF-8 text; rename it and "
            "ingest again"
        )
    return ManifestLayout(manifest, header, base, allow_outside, wanted, tally)


def manifest_row(layout: ManifestLayout, row: dict[str, str], line: int) -> Item | BadRow | None:
    """One manifest row as an item, a bad row naming its line, or None (another role)."""
    manifest = layout.manifest
    if layout.role is not None and (found := (row.get("role") or "").strip()) != layout.role:
        layout.tally.skipped[found or "(empty)"] += 1
        return None
    name = (row.get("path") or "").strip()
    # Lexical (no syscalls: manifests can hold millions of rows); the absolute form, as
    # images store it, so that a failure is cleared when the row later succeeds.
    joined = os.path.normpath(os.path.join(layout.base, name)) if name else ""
    try:
        if any(row.get(c) is None for c in REQUIRED_COLUMNS):
            raise RejectedItem(
                "manifest", f"{manifest}:{line}: row has fewer columns than the header"
            )
        if not name:
            raise RejectedItem("manifest", f"{manifest}:{line}: the path is empty")
        lat = manifest_number(row, "lat", line, manifest)
        lon = manifest_number(row, "lon", line, manifest)
        if lat is None or lon is None:
            raise RejectedItem("manifest", f"{manifest}:{line}: lat and lon are required")
        check_position(lat, lon, f"{manifest}:{line}")
        # Links inside the manifest's folder are trusted like the folder itself.
        if not layout.allow_outside and not joined.startswith(layout.base_prefix):
            raise RejectedItem(
                "outside-manifest",
                f"{manifest}:{line}: {name} leads outside the manifest's folder "
                "(refused unless paths outside it are allowed)",
            )
        return Item(
            path=joined,
            lat=lat,
            lon=lon,
            heading_deg=manifest_number(row, "heading", line, manifest),
            alt_m=manifest_number(row, "alt_m", line, manifest),
        )
    except RejectedItem as exc:
        return BadRow(path=joined or f"{manifest}:{line}", error=exc)


def manifest_rows(
    layout: ManifestLayout, text: Iterable[str], first_line: int
) -> Iterator[Item | BadRow]:
    """The rows of manifest text that starts at line ``first_line`` (after the header)."""
    reader = csv.DictReader(text, fieldnames=layout.header)
    for row in reader:
        found = manifest_row(layout, row, first_line - 1 + reader.line_num)
        if found is not None:
            yield found


def not_utf8(manifest: Path) -> ConfigError:
    """The error for a manifest that is not UTF-8 text, naming its first bad line."""
    decoder = codecs.getincrementaldecoder("utf-8")()
    line = 1
    with open(manifest, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            try:
                decoder.decode(block)
            except UnicodeDecodeError as exc:
                # exc.start counts from the bytes the decoder held back plus this block.
                held = len(exc.object) - len(block)
                line += block.count(b"\n", 0, max(0, exc.start - held))
                break
            line += block.count(b"\n")
    where = f"{shown(str(manifest))}:{line}"
    return ConfigError(f"{where}: not UTF-8 text (save the manifest as UTF-8)")


def manifest_header(manifest: Path) -> list[str]:
    """The stripped column names of a manifest's header."""
    try:
        with open(manifest, newline="", encoding="utf-8-sig") as handle:
            return [c.strip() for c in next(csv.reader(handle), [])]
    except UnicodeDecodeError:
        raise not_utf8(manifest) from None


def count_rows(manifest: Path, role: str | None) -> int:
    """Rows of a manifest that :func:`scan` gives for ``role`` (for a progress total).

    Without a role filter the lines are counted in blocks (0.1 s a million rows); with one
    the CSV is parsed (about 1 s a million rows on 2 busy cores).
    """
    header = manifest_header(manifest)
    wanted = wanted_role(role, "role" in header, manifest)
    if wanted is None:
        with open(manifest, "rb") as handle:
            lines = sum(block.count(b"\n") for block in iter(lambda: handle.read(1 << 20), b""))
        return max(0, lines - 1)
    column = header.index("role")
    try:
        with open(manifest, newline="", encoding="utf-8-sig") as handle:
            rows = csv.reader(handle)
            next(rows, None)
            return sum(1 for row in rows if len(row) > column and row[column].strip() == wanted)
    except UnicodeDecodeError:
        raise not_utf8(manifest) from None


def _manifest(
    manifest: Path, allow_outside: bool, role: str | None, tally: Tally
) -> Iterator[Item | BadRow]:
    try:
        with open(manifest, newline="", encoding="utf-8-sig") as handle:
            reader = csv.DictReader(handle)
            layout = manifest_layout(manifest, reader.fieldnames, allow_outside, role, tally)
            yield from manifest_rows(layout, handle, reader.line_num + 1)
    except UnicodeDecodeError:
        raise not_utf8(manifest) from None
