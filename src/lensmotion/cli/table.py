"""Plain-text tables for the commands' human-readable output: columns aligned, numbers right-aligned."""

from __future__ import annotations

import numbers

__all__ = ["format_table", "format_value", "format_rows"]


def format_value(value):
    """A cell's text: floats with 5 significant digits, None as '-', everything else as ``str``.

    Parameters
    ----------
    value : object

    Returns
    -------
    str
    """
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.5g}"
    return str(value)


def format_table(columns, rows):
    """Lines of an aligned table: a header, a rule, one line per row.

    Parameters
    ----------
    columns : sequence of str
        Column headers, which are also the keys of each row.
    rows : sequence of dict
        Cells by column (a missing key is an empty cell).

    Returns
    -------
    str
        The table, lines joined by newlines (no trailing newline).
    """
    cells = [[format_value(row.get(column)) if column in row else "" for column in columns] for row in rows]
    numeric = [all(isinstance(row.get(column), numbers.Number) for row in rows if row.get(column) is not None)
               for column in columns]
    widths = [max([len(column)] + [len(line[index]) for line in cells]) for index, column in enumerate(columns)]

    def line(texts):
        return "  ".join(text.rjust(width) if right else text.ljust(width)
                         for text, width, right in zip(texts, widths, numeric)).rstrip()

    return "\n".join([line(columns), line(["-" * width for width in widths])] + [line(texts) for texts in cells])


def format_rows(rows):
    """Lines of a two-column table: names left-aligned to the longest, then their values.

    Parameters
    ----------
    rows : sequence of (str, object)
        Name and value of each line (values through :func:`format_value`).

    Returns
    -------
    str
    """
    rows = list(rows)
    width = max((len(name) for name, _ in rows), default=0)
    return "\n".join(f"{name:<{width}}  {format_value(value)}".rstrip() for name, value in rows)
