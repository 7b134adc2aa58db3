"""CSV that a spreadsheet opens as data, never as formulas (CSV injection, OWASP).

A cell that begins with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return is a formula to
Excel, LibreOffice and Sheets (``=HYPERLINK(...)``, ``+cmd|' /C calc'!A0``, ``@SUM(...)``):
free text a participant typed, a value a user passed, would run when the export is opened.
Every CSV the project writes goes through :func:`writer` or :func:`dict_writer`, which prefix
such a *text* cell with a single quote; numbers, and text that is a plain number (``-0.5``,
``+1e-3``, ``-inf``), are written as they are. The JSON beside an export keeps the exact text.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping
from typing import Any

#: The first characters that make a spreadsheet read a cell as a formula.
TRIGGERS = ("=", "+", "-", "@", "\t", "\r")


def safe_cell(value: Any) -> Any:
    """``value``, or a text that would be read as a formula with a ``'`` in front of it."""
    if not isinstance(value, str) or not value.startswith(TRIGGERS):
        return value
    try:
        float(value)  # "-0.5", "+1e-3": a number, not a formula
        return value
    except ValueError:
        return "'" + value


class _Writer:
    """``csv.writer`` whose cells pass through :func:`safe_cell`."""

    def __init__(self, f: Any, **kwargs: Any) -> None:
        self._w = csv.writer(f, **kwargs)

    def writerow(self, row: Iterable[Any]) -> Any:
        return self._w.writerow([safe_cell(v) for v in row])

    def writerows(self, rows: Iterable[Iterable[Any]]) -> None:
        for row in rows:
            self.writerow(row)


class _DictWriter(csv.DictWriter):
    """``csv.DictWriter`` whose values pass through :func:`safe_cell`."""

    def writerow(self, rowdict: Mapping[str, Any]) -> Any:
        return super().writerow({k: safe_cell(v) for k, v in rowdict.items()})

    def writerows(self, rowdicts: Iterable[Mapping[str, Any]]) -> None:
        for row in rowdicts:
            self.writerow(row)


def writer(f: Any, **kwargs: Any) -> _Writer:
    """A ``csv.writer`` on ``f`` that neutralises formula-like text cells."""
    return _Writer(f, **kwargs)


def dict_writer(f: Any, fieldnames: Iterable[str], **kwargs: Any) -> _DictWriter:
    """A ``csv.DictWriter`` on ``f`` that neutralises formula-like text values."""
    return _DictWriter(f, fieldnames=list(fieldnames), **kwargs)


def csv_text(rows: Iterable[Iterable[Any]]) -> str:
    """The rows (header first) as CSV text, ``\\n`` line ends, cells neutralised."""
    import io

    buf = io.StringIO()
    writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()
