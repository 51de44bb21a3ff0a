"""The one error every data reader raises for a malformed source file.

A reader never lets a raw ``ValueError``/``IndexError`` escape from deep inside its parsing:
it says which file, which line (1-based, as an editor shows it) and which field is wrong, so
that a user can open the file at that line and see the problem. A damaged container (a
``.7z`` archive) has no line to point at: its error names the file alone.
"""

from __future__ import annotations

from pathlib import Path


class DataFormatError(ValueError):
    """A source file does not follow its format.

    Attributes:
        path: the file, as given to the reader.
        line: 1-based line number of the offending line, or None where the file has no
            lines to point at (a damaged ``.7z`` archive, one over a size limit).
        field: name of the offending field (``"lat"``, ``"n_points"``...), or None when the
            whole line is wrong.
        point: 1-based index of the offending point within its line, or None.
        reason: what is wrong, e.g. ``"'abc' is not a number"``.

    ``str()`` reads ``M1_example.dat:17: field 'lat' of point 3: 'abc' is not a number``;
    without a line, ``sample_m3.so6.7z: damaged archive: the unpacked data fail their CRC check``.
    """

    def __init__(self, path: str | Path, line: int | None, field: str | None, reason: str, *, point: int | None = None):
        self.path = Path(path)
        self.line = None if line is None else int(line)
        self.field = field
        self.point = point
        self.reason = reason
        super().__init__(str(self))

    def __reduce__(self):
        return (_rebuild, (self.path, self.line, self.field, self.reason, self.point))

    def __str__(self) -> str:
        where = []
        if self.field is not None:
            where.append(f"field {self.field!r}")
        if self.point is not None:
            where.append(f"of point {self.point}" if where else f"point {self.point}")
        location = self.path.name if self.line is None else f"{self.path.name}:{self.line}"
        return f"{location}: {' '.join(where)}: {self.reason}" if where else f"{location}: {self.reason}"


def _rebuild(path, line, field, reason, point):
    """Unpickle a :class:`DataFormatError` (its constructor takes more than ``args``)."""
    return DataFormatError(path, line, field, reason, point=point)


class MissingDataError(FileNotFoundError):
    """A data file a source needs is not where it is expected (``torchrl-atc data fetch``)."""
