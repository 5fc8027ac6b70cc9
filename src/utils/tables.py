"""Results tables: rich on the console, Markdown for files."""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence


def _fmt(value: float, scale: float, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else fmt.format(value * scale)


def summary_rows(summary: Mapping[str, Mapping[str, float]],
                 columns: Sequence[tuple]) -> tuple[list[str], list[list[str]]]:
    """Header and text rows of per-method means; ``columns``: ``(record key, title, scale, format)``
    each (``src.evaluation.scenes.SUMMARY_COLUMNS``)."""
    header = ["method", "scenes"] + [c[1] for c in columns]
    rows = [[str(s["label"]), str(s["scenes"])] + [_fmt(s.get(key, math.nan), scale, fmt) for key, _, scale, fmt in columns]
            for s in summary.values()]
    return header, rows


def print_summary(summary: Mapping[str, Mapping[str, float]], title: str, columns: Sequence[tuple]) -> None:
    """Print the per-method means with rich (plain text when not a terminal)."""
    from rich.console import Console
    from rich.table import Table

    header, rows = summary_rows(summary, columns)
    table = Table(title=title)
    for i, name in enumerate(header):
        table.add_column(name, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    Console(width=max(100, 14 * len(header))).print(table)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def csv_text(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    """``header`` and ``rows`` as CSV text (RFC 4180 quoting: a cell with a comma or quote is quoted)."""
    import csv
    import io

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()
