"""The reproduction report: report.md, report.html (figures as PNG beside them) and results.json."""

from __future__ import annotations

import datetime
import html
import json
import math
import re
from pathlib import Path

from lensmotion.atomic import write_text_atomic
from lensmotion.reproduce.base import json_number

__all__ = ["format_value", "results_json", "basis_counts", "render_markdown", "render_html", "write_report"]

_PAPER = ('S. McCloskey, K. Muldoon, S. Venkatesha, "Motion Invariance and Custom Blur from Lens Motion", '
          "ICCP 2011")


def format_value(value):
    """A cell: numbers to 4 significant digits, booleans as yes/no, None as a dash."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.4g}"
    return str(value)


def results_json(results):
    """The results.json content: a list of ``{experiment, quantity, paper, lensmotion, tolerance, agrees, basis,
    why, parameter}`` (see :class:`~lensmotion.reproduce.base.Comparison`).

    Parameters
    ----------
    results : sequence of ExperimentResult

    Returns
    -------
    list of dict
    """
    return [comparison.to_dict() for result in results for comparison in result.comparisons]


def _md_cell(value):
    return format_value(value).replace("|", "\\|").replace("\n", " ")


def _md_table(headers, rows):
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(_md_cell(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


_COMPARISON_HEADERS = ("quantity", "paper", "lensmotion", "tolerance", "agrees?", "basis", "why")


def _basis_cell(comparison):
    """``prediction``, ``calibrated: PARAMETER`` or ``by construction``."""
    if comparison.basis == "calibrated":
        return f"calibrated: {comparison.parameter}"
    return comparison.basis.replace("_", " ")


def _comparison_rows(result, *, markdown=True):
    return [(c.quantity, c.paper, c.lensmotion, c.tolerance, ("yes" if c.agrees else "**no**") if markdown
             else c.agrees, _basis_cell(c), c.why) for c in result.comparisons]


def basis_counts(results):
    """``{basis: (agreeing, compared)}`` over every comparison of ``results``, in :data:`BASES` order.

    Parameters
    ----------
    results : sequence of ExperimentResult

    Returns
    -------
    dict
    """
    from lensmotion.reproduce.base import BASES

    comparisons = [c for r in results for c in r.comparisons]
    return {basis: (sum(c.agrees for c in comparisons if c.basis == basis),
                    sum(c.basis == basis for c in comparisons)) for basis in BASES}


def _run_facts(results, run_info):
    agreed = sum(c.agrees for r in results for c in r.comparisons)
    total = sum(len(r.comparisons) for r in results)
    counts = basis_counts(results)
    facts = [("mode", "quick (reduced sizes and repetitions)" if run_info.get("quick") else "full"),
             ("seed", run_info.get("seed")), ("optics", run_info.get("optics")),
             ("tasks ran on", run_info.get("runner")), ("lensmotion version", run_info.get("version")),
             ("written", run_info.get("written")), ("compared quantities agreeing", f"{agreed} of {total}"),
             ("predictions agreeing (nothing in the model was set from these numbers)",
              "{} of {}".format(*counts["prediction"])),
             ("calibrated rows agreeing (a named parameter was set from the number)",
              "{} of {}".format(*counts["calibrated"])),
             ("rows true by construction agreeing (checks of the code, not of the physics)",
              "{} of {}".format(*counts["by_construction"]))]
    return facts


def render_markdown(results, run_info):
    """The Markdown report (figures linked by relative file name)."""
    lines = [f"# lensmotion reproduction of {_PAPER}", ""]
    lines += [f"- **{key}**: {format_value(value) if not isinstance(value, dict) else json.dumps(value)}"
              for key, value in _run_facts(results, run_info)]
    lines += ["", "## Overview", ""]
    lines.append(_md_table(("experiment", "compared", "agree", "time (s)", "status"),
                           [(r.name, len(r.comparisons), sum(c.agrees for c in r.comparisons), r.elapsed_s,
                             "error" if r.error else ("all agree" if r.all_agree else "disagreement"))
                            for r in results]))
    for result in results:
        lines += ["", f"## {result.name}: {result.title}", ""]
        if result.error:
            lines += ["**The experiment did not run:**", "", "```", result.error.rstrip(), "```"]
            continue
        for paragraph in result.summary:
            lines += [paragraph, ""]
        if result.comparisons:
            lines.append(_md_table(_COMPARISON_HEADERS, _comparison_rows(result)))
            lines.append("")
        for table in result.tables:
            lines += [f"**{table.title}**", "", _md_table(table.headers, table.rows), ""]
        for figure in result.figures:
            lines += [f"![{figure.caption}]({figure.filename})", "", f"*{figure.caption}*", ""]
        if result.settings:
            lines += [f"Settings: `{json.dumps(result.settings, default=json_number)}`", ""]
    return "\n".join(lines).rstrip() + "\n"


def _inline_html(text):
    """Escape text and turn the Markdown inline forms used in summaries (`code`, **bold**, *em*) into HTML."""
    escaped = html.escape(text)
    escaped = re.sub(r"`([^`]+)`", r"<code>\1</code>", escaped)
    escaped = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", escaped)
    return re.sub(r"(?<![\w*])\*([^*]+)\*(?![\w*])", r"<em>\1</em>", escaped)


def _html_table(headers, rows, agree_column=None):
    parts = ["<table>", "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in headers) + "</tr>"]
    for row in rows:
        cells = []
        for index, cell in enumerate(row):
            text = format_value(cell).replace("**", "")
            css = ""
            if index == agree_column:
                css = ' class="ok"' if text == "yes" else ' class="bad"'
            cells.append(f"<td{css}>{html.escape(text)}</td>")
        parts.append("<tr>" + "".join(cells) + "</tr>")
    parts.append("</table>")
    return "\n".join(parts)


_STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;line-height:1.45;color:#222}
table{border-collapse:collapse;margin:0.8em 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:left;
vertical-align:top}th{background:#eee}td.ok{background:#e4f6e4}td.bad{background:#fadcdc}
img{max-width:100%;border:1px solid #ddd}figure{margin:1em 0}figcaption{font-style:italic;color:#444}
pre{background:#f6f6f6;padding:0.6em;overflow-x:auto}code{background:#f3f3f3;padding:0 2px}"""


def render_html(results, run_info):
    """The HTML report (figures as <img> with relative file names)."""
    title = f"lensmotion reproduction of {_PAPER}"
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>", "<ul>"]
    for key, value in _run_facts(results, run_info):
        shown = json.dumps(value) if isinstance(value, dict) else format_value(value)
        parts.append(f"<li><strong>{html.escape(key)}</strong>: {html.escape(shown)}</li>")
    parts += ["</ul>", "<h2>Overview</h2>"]
    parts.append(_html_table(("experiment", "compared", "agree", "time (s)", "status"),
                             [(r.name, len(r.comparisons), sum(c.agrees for c in r.comparisons), r.elapsed_s,
                               "error" if r.error else ("all agree" if r.all_agree else "disagreement"))
                              for r in results]))
    for result in results:
        parts.append(f'<h2 id="{html.escape(result.name)}">{html.escape(result.name)}: '
                     f"{html.escape(result.title)}</h2>")
        if result.error:
            parts.append(f"<p><strong>The experiment did not run:</strong></p><pre>{html.escape(result.error)}</pre>")
            continue
        parts += [f"<p>{_inline_html(paragraph)}</p>" for paragraph in result.summary]
        if result.comparisons:
            parts.append(_html_table(_COMPARISON_HEADERS, _comparison_rows(result, markdown=False),
                                     agree_column=4))
        for table in result.tables:
            parts += [f"<p><strong>{html.escape(table.title)}</strong></p>", _html_table(table.headers, table.rows)]
        for figure in result.figures:
            parts.append(f'<figure><img src="{html.escape(figure.filename)}" alt="{html.escape(figure.caption)}">'
                         f"<figcaption>{_inline_html(figure.caption)}</figcaption></figure>")
        if result.settings:
            parts.append(f"<p>Settings: <code>{html.escape(json.dumps(result.settings, default=json_number))}</code></p>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(results, out_dir, run_info):
    """Write report.md, report.html and results.json into ``out_dir`` (atomically).

    Parameters
    ----------
    results : list of ExperimentResult
    out_dir : str or pathlib.Path
        The folder the experiments wrote their figures into.
    run_info : dict
        Run facts shown at the top (quick, seed, optics, runner, version); ``written`` is added.

    Returns
    -------
    dict
        ``{"markdown": path, "html": path, "results": path}``.
    """
    out_dir = Path(out_dir)
    run_info = {**run_info, "written": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    paths = {"markdown": out_dir / "report.md", "html": out_dir / "report.html", "results": out_dir / "results.json"}
    write_text_atomic(paths["markdown"], render_markdown(results, run_info))
    write_text_atomic(paths["html"], render_html(results, run_info))
    write_text_atomic(paths["results"], json.dumps(results_json(results), indent=2) + "\n")
    return paths
