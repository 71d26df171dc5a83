"""Write a suite's results: ``DIR/SUITE.json``, ``DIR/SUITE.png``, and ``DIR/report.md``.

``SUITE.json`` holds ``{"results": [rows], "meta": {...}}`` (plus ``"series"``,
the raw samples behind the plot, for suites that draw distributions), the rows
being :func:`bench.common.row`'s. ``report.md`` gathers every suite found in
``DIR``, in :data:`SUITES` order: its settings, its table (one column per
system), the figures quoted from elsewhere labelled as such, and its plot. It is
rewritten after each suite, so a partial run still leaves a coherent report.

Plots are drawn with matplotlib's Agg backend on a bare ``Figure``: no display,
no pyplot state shared between suites.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

from matplotlib.figure import Figure  # noqa: E402  (after choosing the backend)

from .common import ROW_KEYS, Row  # noqa: E402

#: Suites in the order ``report.md`` lists them.
SUITES = ("step", "collision", "ik", "agreement", "service", "scale")

#: Draws a suite's figure from its rows and series.
Plot = Callable[[Figure, Sequence[Row], Mapping[str, Any]], None]

REPORT = "report.md"


# -- writing ---------------------------------------------------------------------------------


def write_suite(
    out: Path | str,
    suite: str,
    rows: Sequence[Row],
    meta: Mapping[str, Any],
    *,
    series: Mapping[str, Any] | None = None,
    plot: Plot | None = None,
    figsize: tuple[float, float] = (11.0, 4.5),
) -> Path:
    """Write ``SUITE.json`` and ``SUITE.png`` into ``out``, then rewrite ``report.md``.

    Args:
        out: Output directory (created if missing).
        suite: Suite name (the files' stem).
        rows: Tidy result rows (:func:`bench.common.row`).
        meta: :func:`bench.common.meta` of the run.
        series: Raw samples behind the plot (JSON-ready), stored beside the rows.
        plot: Draws the figure (default: :func:`bar_plot` of the rows).
        figsize: Figure size [in].

    Returns:
        The path of ``SUITE.json``.

    Raises:
        ValueError: A row lacks one of :data:`bench.common.ROW_KEYS` or has others.
    """
    directory = Path(out)
    directory.mkdir(parents=True, exist_ok=True)
    for index, r in enumerate(rows):
        if tuple(r) != ROW_KEYS:
            raise ValueError(f"rows[{index}]: keys {tuple(r)}, expected {ROW_KEYS}")
    # Rows and meta one item per line, for reading and diffs; the series compact.
    text = (
        '{"results": '
        + json.dumps(list(rows), indent=1, allow_nan=False)
        + ',\n"meta": '
        + json.dumps(dict(meta), indent=1, allow_nan=False)
    )
    if series is not None:
        text += ',\n"series": ' + json.dumps(dict(series), allow_nan=False)
    path = directory / f"{suite}.json"
    path.write_text(text + "}\n")
    figure = Figure(figsize=figsize, layout="constrained")
    (plot or bar_plot)(figure, rows, series or {})
    figure.suptitle(f"{suite}  ({meta.get('cpu', '?')}, {meta.get('date', '?')})", fontsize=9)
    figure.savefig(directory / f"{suite}.png", dpi=110)
    write_report(directory)
    return path


def bar_plot(figure: Figure, rows: Sequence[Row], series: Mapping[str, Any]) -> None:
    """Default plot: one panel per metric (up to four), grouped bars per robot and system."""
    metrics = [m for m in _ordered(r["metric"] for r in rows) if "_ratio_to_" not in m][:4]
    if not metrics:
        figure.text(0.5, 0.5, "no results", ha="center")
        return
    axes = figure.subplots(1, len(metrics), squeeze=False)[0]
    for ax, metric in zip(axes, metrics, strict=True):
        selected = [r for r in rows if r["metric"] == metric]
        grouped_bars(ax, selected)
        ax.set_title(metric, fontsize=9)
        ax.set_ylabel(selected[0]["unit"])
    axes[0].legend(fontsize=7)


def grouped_bars(ax: Any, rows: Sequence[Row], log: bool = False, labels: bool = True) -> None:
    """Draw one group of bars per robot, one bar per system, on ``ax``."""
    robots = _ordered(r["robot"] for r in rows)
    systems = _ordered(r["system"] for r in rows)
    width = 0.8 / max(len(systems), 1)
    values = {(r["robot"], r["system"]): r["value"] for r in rows}
    for k, system in enumerate(systems):
        heights = [values.get((robot, system)) for robot in robots]
        bars = ax.bar(
            [i + (k - (len(systems) - 1) / 2) * width for i in range(len(robots))],
            [math.nan if h is None else h for h in heights],
            width,
            label=system,
        )
        if labels:
            ax.bar_label(bars, fmt="%.3g", fontsize=6)
    ax.set_xticks(range(len(robots)), robots)
    if log:
        ax.set_yscale("log")
    ax.grid(axis="y", alpha=0.3)


# -- reading and the report ------------------------------------------------------------------


def load(path: Path | str) -> dict[str, Any]:
    """Read a ``SUITE.json``; raise ValueError unless it has ``results`` rows and ``meta``."""
    document = json.loads(Path(path).read_text())
    if not isinstance(document, dict) or not isinstance(document.get("meta"), dict):
        raise ValueError(f"{path}: no 'meta' object")
    results = document.get("results")
    if not isinstance(results, list):
        raise ValueError(f"{path}: no 'results' list")
    for index, r in enumerate(results):
        if not isinstance(r, dict) or set(r) != set(ROW_KEYS):
            raise ValueError(f"{path}: results[{index}] is not a row with keys {ROW_KEYS}")
    return document


def table(rows: Sequence[Row]) -> str:
    """Return a Markdown table of ``rows``: one line per (robot, metric), one column per system."""
    systems = _ordered(r["system"] for r in rows)
    keys = _ordered((r["robot"], r["metric"], r["unit"]) for r in rows)
    values = {(r["robot"], r["metric"], r["unit"], r["system"]): r["value"] for r in rows}
    lines = [
        "| robot | metric | unit | " + " | ".join(systems) + " |",
        "|---|---|---|" + "---:|" * len(systems),
    ]
    for robot, metric, unit in keys:
        cells = [
            _format(values[(robot, metric, unit, s)]) if (robot, metric, unit, s) in values else ""
            for s in systems
        ]
        lines.append(f"| {robot} | {metric} | {unit} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def suite_section(suite: str, document: Mapping[str, Any]) -> str:
    """Return the ``report.md`` section of one suite."""
    meta = document["meta"]
    settings = ", ".join(f"{k}={_setting(v)}" for k, v in meta.get("settings", {}).items())
    parts = [
        f"## {suite}",
        "",
        f"{meta.get('date', '?')}, commit {meta.get('commit')}, {meta.get('cpu', '?')} "
        f"({meta.get('cpus_usable', '?')} usable CPUs, load {_load(meta)}).",
        "",
        f"Settings: {settings}." if settings else "",
        "",
        table(document["results"]),
        "",
    ]
    published = meta.get("published")
    if published:
        source = meta.get("published_source", "published")
        parts += [f"Quoted for comparison, {source}:", "", table(published), ""]
    for note in meta.get("notes", []):
        parts.append(f"- {note}")
    if meta.get("notes"):
        parts.append("")
    parts += [f"![{suite}]({suite}.png)", ""]
    return "\n".join(p for p in parts if p is not None)


def write_report(out: Path | str) -> Path:
    """Rewrite ``out/report.md`` from every ``SUITE.json`` in ``out``; return its path.

    ``out`` is made if missing: a run whose every suite failed still says so there.
    """
    directory = Path(out)
    directory.mkdir(parents=True, exist_ok=True)
    found = {p.stem: p for p in directory.glob("*.json")}
    names = [s for s in SUITES if s in found] + sorted(set(found) - set(SUITES))
    documents = {name: load(found[name]) for name in names}
    lines = ["# qpik benchmark report", ""]
    if documents:
        first = documents[names[0]]["meta"]
        installed = ", ".join(
            f"{k} {v}" for k, v in first.get("versions", {}).items() if v is not None
        )
        lines += [
            f"Python {first.get('python')} on {first.get('platform')}; {installed}.",
            "",
            "Every number below was measured in the run that wrote this file, all systems "
            "in the same process, interleaved, after warm-up; figures quoted from elsewhere "
            "are labelled so. Ratios divide by the named reference measured in the same run.",
            "",
        ]
    else:
        lines += ["No suite has written results into this directory yet.", ""]
    for name in names:
        lines.append(suite_section(name, documents[name]))
    path = directory / REPORT
    path.write_text("\n".join(lines))
    return path


def _ordered(items: Any) -> list[Any]:
    """Return the distinct items in order of first appearance."""
    return list(dict.fromkeys(items))


def _format(value: float | None) -> str:
    if value is None:
        return "n/a"
    if value != 0.0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
        return f"{value:.3g}"
    if abs(value) >= 100:
        return f"{value:.0f}"
    return f"{value:.4g}"


def _setting(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value)
    return str(value)


def _load(meta: Mapping[str, Any]) -> str:
    load_average = meta.get("load_average")
    return "?" if not load_average else f"{load_average[0]:.1f}"
