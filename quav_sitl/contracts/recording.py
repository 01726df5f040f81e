"""Recordings and run files (docs/design.md §7): append-only CSV recordings, atomic NPZ run files.

A CSV recording (format ``quav.recording/1``) is UTF-8 text with ``\\n`` line endings::

    # quav.recording/1
    # run_id: 7
    # scenario: "hover"
    vehicle,run_id,seq,t_s,t_us,pos_enu_m_0,...
    1,7,0,0.0,0,0.1,...

- Metadata: ``#`` lines at the top, the format line first, then one ``# key: <JSON value>`` line per key
  (keys match ``[A-Za-z_][A-Za-z0-9_.-]*``).
- One header line of column names (``[A-Za-z_][A-Za-z0-9_]*``, unique), then one row per record.
- Cells: floats in ``repr`` form, so they read back exactly (infinities as ``inf``/``-inf``); NaN and None
  as an empty cell; booleans as ``1``/``0``; integers in decimal; strings as they are, or quoted as in
  RFC 4180 when they hold a comma, a double quote or a line break (such a cell may span lines). In a
  string column an empty string and None are the same empty cell.
- The writer flushes to the OS every `flush_every` rows and on close, so a writer killed with SIGKILL
  loses at most the rows since its last flush; a reader accepts a file cut at any byte and drops the
  partial last row or line.
- A writer never clobbers an existing file: FileExistsError, unless ``append=True``, which continues a
  recording with the same columns and metadata (first dropping a partial last row left by a killed
  writer: readers ignore it anyway, and appending after it would corrupt the next row).

Readers type columns from `quav_sitl.contracts.schema` (telemetry, truth, forecast and alert columns, truth
also
with the ``true_`` prefix): numbers as float64 (an empty cell is NaN), strings as numpy ``str`` arrays,
integers and booleans as int64 -- or as float64 with NaN when the column has an empty cell (a joined file's
truth-only rows have no ``seq``). Other columns are float64 when every cell is a number or empty, else
``str``.

An NPZ run file holds named arrays plus the metadata as a JSON string array under ``__metadata__``. It is
written to ``.<name>.tmp-<pid>`` in the same directory, fsynced and renamed over the final name, so the
final name holds either the previous file or the complete new one. A writer killed while writing leaves
its temporary behind; the next successful write of the same name removes it. Object arrays are refused
on writing and reading: run files are never unpickled.
"""

from __future__ import annotations

import csv
import glob
import json
import math
import os
import re
import tokenize
import zipfile
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np

from quav_sitl.contracts import schema

__all__ = [
    "FORMAT",
    "CsvRecordingWriter",
    "Recording",
    "read_csv_recording",
    "read_npz",
    "remove_stale_temporaries",
    "write_npz_atomic",
]

FORMAT = "quav.recording/1"
_FORMAT_LINE = f"# {FORMAT}"
_METADATA_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*")
_METADATA_LINE = re.compile(r"# ([A-Za-z_][A-Za-z0-9_.\-]*): (.*)")
_COLUMN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NEEDS_QUOTES = re.compile(r'[",\r\n]')
_NPZ_METADATA = "__metadata__"


def _metadata_lines(metadata: Mapping[str, Any]) -> list[str]:
    lines = [_FORMAT_LINE]
    for key, value in metadata.items():
        if not isinstance(key, str) or not _METADATA_KEY.fullmatch(key):
            raise ValueError(f"metadata key {key!r} must match {_METADATA_KEY.pattern}")
        try:
            text = json.dumps(value, allow_nan=False)
        except (TypeError, ValueError) as error:
            raise ValueError(f"metadata {key!r} is not JSON-serialisable: {error}") from None
        lines.append(f"# {key}: {text}")
    return lines


def _quoted(text: str) -> str:
    """A string cell, quoted (RFC 4180) if it holds a comma, a double quote or a line break."""
    return text if _NEEDS_QUOTES.search(text) is None else '"' + text.replace('"', '""') + '"'


def _cell(value: Any) -> str:
    """One value as CSV cell text; raises TypeError for values a recording cannot hold."""
    kind = type(value)
    if kind is float:
        return float.__repr__(value) if value == value else ""
    if kind is int:
        return int.__repr__(value)
    if kind is str:
        return _quoted(value)
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return "1" if value else "0"
    if isinstance(value, np.generic):  # numpy scalars (np.float64 would otherwise repr as "np.float64(...)")
        return _cell(value.item())
    if isinstance(value, float):
        return _cell(float(value))
    if isinstance(value, int):
        return _cell(int(value))
    if isinstance(value, str):
        return _quoted(str.__str__(value))
    raise TypeError(f"a recording cannot hold a value of type {kind.__name__}")


class CsvRecordingWriter:
    """Writes a CSV recording row by row; a context manager. The file is opened (created) here.

    `metadata` values must be JSON-serialisable. Flushes to the OS every `flush_every` rows and on
    `close`. With ``append=True`` an existing recording with the same columns and metadata is continued;
    otherwise an existing `path` raises FileExistsError.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        columns: Iterable[str],
        *,
        metadata: Mapping[str, Any],
        flush_every: int = 200,
        append: bool = False,
    ) -> None:
        self._path = Path(path)
        self._columns = tuple(columns)
        if not self._columns:
            raise ValueError("a recording needs at least one column")
        for column in self._columns:
            if not isinstance(column, str) or not _COLUMN_NAME.fullmatch(column):
                raise ValueError(f"column name {column!r} must match {_COLUMN_NAME.pattern}")
        if len(set(self._columns)) != len(self._columns):
            duplicates = sorted({c for c in self._columns if self._columns.count(c) > 1})
            raise ValueError(f"duplicate column names: {', '.join(duplicates)}")
        if type(flush_every) is not int or flush_every < 1:
            raise ValueError(f"flush_every must be an integer >= 1, got {flush_every!r}")
        self._flush_every = flush_every
        head = _metadata_lines(metadata)
        if append and self._path.exists():
            self._check_appendable(json.loads(json.dumps(dict(metadata))))
            self._file = open(self._path, "a", encoding="utf-8", newline="")
        else:
            self._file = open(self._path, "x", encoding="utf-8", newline="")
            self._file.write("\n".join([*head, ",".join(self._columns)]) + "\n")
            self._file.flush()
        self._unflushed = 0

    def _check_appendable(self, metadata: dict[str, Any]) -> None:
        parsed = _parse(self._path.read_bytes(), str(self._path))
        if not parsed.columns:
            raise ValueError(f"{self._path}: cannot append: the file has no complete header line")
        if parsed.columns != self._columns:
            raise ValueError(f"{self._path}: cannot append: the file's columns differ from the writer's")
        if parsed.metadata != metadata:
            keys = sorted(
                key
                for key in parsed.metadata.keys() | metadata.keys()
                if parsed.metadata.get(key, ...) != metadata.get(key, ...)
            )
            raise ValueError(f"{self._path}: cannot append: metadata differs in {', '.join(keys)}")
        with open(self._path, "r+b") as file:
            file.truncate(parsed.end)  # drop a partial last row

    @property
    def path(self) -> Path:
        return self._path

    @property
    def columns(self) -> tuple[str, ...]:
        return self._columns

    def write_row(self, values: Sequence[object]) -> None:
        """Append one row: one value per column (int, float, bool, str, None or a numpy scalar)."""
        if self._file.closed:
            raise ValueError(f"{self._path}: the recording is closed")
        if len(values) != len(self._columns):
            raise ValueError(
                f"{self._path}: row has {len(values)} values, expected {len(self._columns)} (one per column)"
            )
        try:
            cells = [_cell(value) for value in values]
        except TypeError:
            for column, value in zip(self._columns, values, strict=True):
                try:
                    _cell(value)
                except TypeError as error:
                    raise TypeError(f"{self._path}: column {column!r}: {error}") from None
            raise
        line = ",".join(cells)
        if line == "":  # a single empty cell: an empty line would read as a row with no fields
            line = '""'
        self._file.write(line + "\n")
        self._unflushed += 1
        if self._unflushed >= self._flush_every:
            self.flush()

    def flush(self) -> None:
        """Hand the rows written so far to the OS (a later SIGKILL does not lose them)."""
        self._file.flush()
        self._unflushed = 0

    def close(self) -> None:
        """Flush and close; closing again does nothing."""
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        self.close()


@dataclass(frozen=True, eq=False)
class Recording:
    """A recording read back: its metadata, its columns and one array per column."""

    metadata: dict[str, Any]
    columns: tuple[str, ...]
    data: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.data[self.columns[0]]) if self.columns else 0


@dataclass(frozen=True)
class _Parsed:
    metadata: dict[str, Any]
    columns: tuple[str, ...]
    rows: list[list[str]]
    row_lines: list[int]  # each row's first line number in the file (1-based)
    end: int  # the byte length of the complete part of the file


def _parse(raw: bytes, name: str) -> _Parsed:
    """Split a recording's bytes into metadata, header and rows, dropping a partial end (a cut file)."""
    end = raw.rfind(b"\n") + 1  # a last line without its newline is partial
    try:
        text = raw[:end].decode("utf-8")
    except UnicodeDecodeError as error:
        raise ValueError(f"{name}: not UTF-8 text (byte {error.start})") from None
    lines = text.split("\n")[:-1]
    metadata: dict[str, Any] = {}
    if not lines:
        return _Parsed(metadata, (), [], [], end)
    if lines[0].rstrip("\r") != _FORMAT_LINE:
        raise ValueError(
            f"{name}: line 1: not a quav recording (expected {_FORMAT_LINE!r}, got {lines[0][:40]!r})"
        )
    index = 1
    while index < len(lines) and lines[index].startswith("#"):
        match = _METADATA_LINE.fullmatch(lines[index].rstrip("\r"))
        if match is None:
            raise ValueError(f"{name}: line {index + 1}: not a '# key: <JSON value>' metadata line")
        key, value = match.groups()
        if key in metadata:
            raise ValueError(f"{name}: line {index + 1}: duplicate metadata key {key!r}")
        try:
            metadata[key] = json.loads(value)
        except ValueError:
            raise ValueError(f"{name}: line {index + 1}: metadata {key!r} is not a JSON value") from None
        index += 1
    if index == len(lines):  # the header line is not complete yet
        return _Parsed(metadata, (), [], [], end)
    header_line = index + 1
    try:
        columns = tuple(next(csv.reader([lines[index].rstrip("\r")], strict=True)))
    except csv.Error as error:  # e.g. an unclosed quote
        raise ValueError(f"{name}: line {header_line}: {error}") from None
    if "" in columns or len(set(columns)) != len(columns):
        raise ValueError(f"{name}: line {header_line}: column names must be nonempty and unique")
    data_lines = lines[index + 1 :]
    # Our writer puts double quotes only in quoted cells, two per cell plus two per escaped quote, so an
    # odd count means the file was cut inside a quoted cell that spans lines.
    cut_in_quotes = sum(line.count('"') for line in data_lines) % 2 == 1
    reader = csv.reader((line + "\n" for line in data_lines), strict=True)
    rows: list[list[str]] = []
    row_lines: list[int] = []
    done = 0  # data lines consumed by complete rows
    try:
        for row in reader:
            line_number = header_line + 1 + done
            if len(row) != len(columns):
                raise ValueError(
                    f"{name}: line {line_number}: expected {len(columns)} fields, got {len(row)}"
                )
            rows.append(row)
            row_lines.append(line_number)
            done = reader.line_num
    except csv.Error as error:
        if not (cut_in_quotes and reader.line_num == len(data_lines)):
            raise ValueError(f"{name}: line {header_line + 1 + done}: {error}") from None
        end -= sum(len(line.encode("utf-8")) + 1 for line in data_lines[done:])
    return _Parsed(metadata, columns, rows, row_lines, end)


def _schema_column_kinds() -> dict[str, str]:
    kinds: dict[str, str] = {}
    for cls in schema.SCHEMAS.values():
        kinds.update(zip(schema.columns(cls), schema.column_kinds(cls), strict=True))
    truth = schema.Truth
    kinds.update(zip(schema.columns(truth, prefix="true_"), schema.column_kinds(truth), strict=True))
    return kinds


def _number(cell: str) -> float:
    return float(cell) if cell else math.nan


def _text_array(cells: Sequence[str]) -> np.ndarray:
    """Text cells as an object array of str: numpy's fixed-width str dtype would drop trailing NULs."""
    out = np.empty(len(cells), dtype=object)
    out[:] = list(cells)
    return out


def _column_array(kind: str | None, cells: Sequence[str], where: tuple[str, str, list[int]]) -> np.ndarray:
    """One column's cells as an array of the column's kind; `where` (file, column, row lines) for errors."""
    name, column, row_lines = where
    if kind == "str":
        return _text_array(cells)
    if kind in ("int", "bool") and all(cells):
        convert, dtype, what = int, np.int64, "an integer"
    else:  # numbers, and integer columns with empty cells (e.g. the telemetry side of a truth-only row)
        convert, dtype, what = _number, np.float64, "a number"
    try:
        return np.array([convert(cell) for cell in cells], dtype=dtype)
    except (ValueError, OverflowError):
        if kind is None:
            return _text_array(cells)
        for cell, line in zip(cells, row_lines, strict=True):
            try:
                np.array([convert(cell)], dtype=dtype)
            except (ValueError, OverflowError):
                raise ValueError(
                    f"{name}: line {line}: column {column!r} must be {what}, got {cell!r}"
                ) from None
        raise


def read_csv_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a CSV recording, which may have been cut at any byte (its partial end is dropped).

    Raises ValueError, naming the file and line, for a file that is malformed rather than cut.
    """
    name = str(path)
    parsed = _parse(Path(path).read_bytes(), name)
    kinds = _schema_column_kinds()
    cells_by_column = list(zip(*parsed.rows, strict=True)) if parsed.rows else [()] * len(parsed.columns)
    data = {
        column: _column_array(kinds.get(column), cells, (name, column, parsed.row_lines))
        for column, cells in zip(parsed.columns, cells_by_column, strict=True)
    }
    return Recording(metadata=parsed.metadata, columns=parsed.columns, data=data)


def write_npz_atomic(
    path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray], metadata: Mapping[str, Any]
) -> None:
    """Write a run file: `arrays` plus `metadata` (JSON) under ``__metadata__``, complete or not at all.

    Replaces an existing file at `path`, atomically. On any exception the temporary file is removed and
    `path` is untouched.
    """
    path = Path(path)
    entries: dict[str, np.ndarray] = {}
    for key, value in arrays.items():
        if not isinstance(key, str) or not key or key == _NPZ_METADATA:
            raise ValueError(f"array name {key!r} must be a nonempty string other than {_NPZ_METADATA!r}")
        array = np.asarray(value)
        if array.dtype.hasobject:
            raise ValueError(f"array {key!r} has dtype object; run files hold no Python objects")
        entries[key] = array
    try:
        entries[_NPZ_METADATA] = np.array(json.dumps(dict(metadata), allow_nan=False))
    except (TypeError, ValueError) as error:
        raise ValueError(f"metadata is not JSON-serialisable: {error}") from None
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(temporary, "wb") as file:
            with zipfile.ZipFile(file, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
                for key, array in entries.items():  # as np.savez does, without its keyword-name clashes
                    with archive.open(f"{key}.npy", mode="w", force_zip64=True) as member:
                        np.lib.format.write_array(member, array, allow_pickle=False)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)
    remove_stale_temporaries(path)


_TEMPORARY_PID = re.compile(r"\.tmp-([0-9]+)")


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries ``.<name>.tmp-<pid>`` of `path` left by writers that were killed (SIGKILL
    or a power cut lets no writer clean up); a temporary of a live process is left alone. Returns the
    paths removed. `write_npz_atomic` calls it after each successful write."""
    path = Path(path)
    removed: list[Path] = []
    prefix = f".{path.name}"
    for candidate in path.parent.glob(f"{glob.escape(prefix)}.tmp-*"):
        match = _TEMPORARY_PID.fullmatch(candidate.name[len(prefix) :])
        if match is None or _process_alive(int(match.group(1))):
            continue
        candidate.unlink(missing_ok=True)
        removed.append(candidate)
    return removed


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):  # another user's process, or not a pid: leave it alone
        return True
    return True


def _fsync_directory(directory: Path) -> None:
    """Make a rename in `directory` durable (where the OS supports opening directories)."""
    if not hasattr(os, "O_DIRECTORY"):
        return
    descriptor = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


_CORRUPTED = (EOFError, OSError, zipfile.BadZipFile, zlib.error, SyntaxError, tokenize.TokenError)


def read_npz(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a run file written by `write_npz_atomic`: (arrays, metadata). Never unpickles.

    Raises ValueError naming the file for anything else: a pickle, a truncated or corrupted archive.
    """
    try:
        loaded = np.load(path, allow_pickle=False)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    except EOFError:  # an empty file
        raise ValueError(f"{path}: not an NPZ run file (empty or truncated)") from None
    except zipfile.BadZipFile as error:  # a cut or corrupted archive
        raise ValueError(f"{path}: not an NPZ run file ({error})") from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an NPZ run file")
    with loaded:
        arrays: dict[str, np.ndarray] = {}
        for key in loaded.files:
            try:
                arrays[key] = loaded[key]
            except ValueError as error:
                if "allow_pickle" not in str(error):
                    raise ValueError(f"{path}: array {key!r} is corrupted ({error})") from None
                raise ValueError(
                    f"{path}: array {key!r} cannot be read without unpickling ({error})"
                ) from None
            # a bad CRC, a cut member, a header numpy cannot parse (its parser raises these), a flipped
            # offset (zipfile seeks to a negative position: OSError)
            except _CORRUPTED as error:
                raise ValueError(f"{path}: array {key!r} is corrupted ({error})") from None
    text = arrays.pop(_NPZ_METADATA, None)
    if text is None or text.dtype.kind != "U" or text.ndim != 0:
        raise ValueError(f"{path}: no {_NPZ_METADATA!r} JSON string; not a quav run file")
    try:
        metadata = json.loads(str(text))
    except ValueError:
        raise ValueError(f"{path}: {_NPZ_METADATA!r} is not valid JSON") from None
    return arrays, metadata
