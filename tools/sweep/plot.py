"""A sweep's outcome over one or two swept parameters, and why trials failed.

One parameter: the success rate per value (or a metric per trial and its mean); two: a map of
the success rate (or the metric's mean) with each cell's count. Parameters with many values
(random samples) are grouped into bins. Beside it, the reasons of the trials that did not
succeed: the row's status for a trial that did not finish (error, timeout, died, refused), or
the success field being false. Other swept parameters are pooled, and the title says so.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

MAX_CATEGORIES = 12  # more distinct numbers than this are binned
BINS = 8
OK = "ok"


class PlotError(ValueError):
    """A plot that cannot be drawn from these rows: one line, exit 2."""


def default_success_field(rows: Sequence[dict[str, Any]]) -> str | None:
    """`result.grasped` where the bench has it, else its first boolean result, else None
    (success is then the trial finishing)."""
    fields = [
        k for row in rows if row.get("status") == OK for k, v in row.items() if isinstance(v, bool)
    ]
    results = [k for k in dict.fromkeys(fields) if k.startswith("result.")]
    if "result.grasped" in results:
        return "result.grasped"
    return results[0] if results else None


def succeeded(row: dict[str, Any], success: str | None) -> bool:
    return row.get("status") == OK and (success is None or bool(row.get(success)))


def failure_reason(row: dict[str, Any], success: str | None) -> str | None:
    """Why a row is not a success, short enough for a bar label; None if it is one."""
    if row.get("status") != OK:
        error = str(row.get("error") or "")
        short = error.split(":")[0].split(" (")[0][:40]
        return f"{row.get('status')}: {short}" if error else str(row["status"])
    if success is not None and not row.get(success):
        return f"{success.removeprefix('result.')} false"
    return None


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def axis_labels(values: Sequence[Any]) -> tuple[list[str], list[int]]:
    """Labels of an axis and each value's index on it: categories in first-seen (numbers in
    sorted) order, or bins when there are too many distinct numbers."""
    distinct = list(dict.fromkeys(values))
    if all(_is_number(v) for v in distinct):
        if len(distinct) > MAX_CATEGORIES:
            edges = np.histogram_bin_edges([float(v) for v in values], bins=BINS)
            index = np.clip(np.digitize(values, edges[1:-1]), 0, BINS - 1)
            labels = [f"{edges[i]:.3g}-{edges[i + 1]:.3g}" for i in range(BINS)]
            return labels, [int(i) for i in index]
        distinct.sort()
    return [_label(v) for v in distinct], [distinct.index(v) for v in values]


def _label(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def plot_sweep(
    rows: Sequence[dict[str, Any]],
    swept: Sequence[str],
    path: Path,
    *,
    success: str | None = None,
    metric: str | None = None,
) -> Path:
    """Write the figure (PNG, SVG or PDF by extension); `swept` are the space's parameters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        raise PlotError("no rows to plot")
    varied = [n for n in swept if len({_label(r.get(f"param.{n}")) for r in rows}) > 1]
    shown = varied[:2]
    fig, (main, reasons) = plt.subplots(
        1, 2, figsize=(12, 5.5), gridspec_kw={"width_ratios": [3, 1.4]}
    )
    what = metric or (f"success rate ({success})" if success else "finished rate")
    if len(shown) == 2:
        _map(fig, main, rows, shown, success, metric)
    elif len(shown) == 1:
        _line(main, rows, shown[0], success, metric)
    else:
        _single(main, rows, success, metric)
    pooled = [n for n in varied if n not in shown]
    title = f"{rows[0]['scenario']}: {what}, {len(rows)} trials"
    main.set_title(title + (f" (pooled over {', '.join(pooled)})" if pooled else ""))
    _reasons(reasons, rows, success)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except (OSError, ValueError) as exc:
        raise PlotError(f"cannot write plot {path}: {exc}") from None
    finally:
        plt.close(fig)
    return Path(path)


def _values(rows: Sequence[dict[str, Any]], metric: str) -> list[float]:
    values = []
    for row in rows:
        value = row.get(metric)
        values.append(float(value) if _is_number(value) else math.nan)
    if all(math.isnan(v) for v in values):
        raise PlotError(f"no row has a number in {metric!r}")
    return values


def _cell_stats(
    rows: Sequence[dict[str, Any]],
    index: Sequence[int],
    success: str | None,
    metric: str | None,
    cells: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: the success rate or the metric's mean, and the number of trials."""
    total = np.zeros(cells)
    value = np.zeros(cells)
    metrics = _values(rows, metric) if metric else None
    for k, (row, cell) in enumerate(zip(rows, index, strict=True)):
        if metrics is not None:
            if math.isnan(metrics[k]):
                continue
            value[cell] += metrics[k]
        else:
            value[cell] += succeeded(row, success)
        total[cell] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return value / total, total


def _line(
    ax: Any, rows: Sequence[dict[str, Any]], name: str, success: str | None, metric: str | None
) -> None:
    labels, index = axis_labels([r.get(f"param.{name}") for r in rows])
    mean, count = _cell_stats(rows, index, success, metric, len(labels))
    positions = np.arange(len(labels))
    if metric:
        ax.scatter(index, _values(rows, metric), s=12, alpha=0.5, label="trials")
        ax.plot(positions, mean, "o-", color="black", label="mean")
        ax.legend()
        ax.set_ylabel(metric)
    else:
        ax.bar(positions, mean, color="tab:green")
        for x, (rate, n) in enumerate(zip(mean, count, strict=True)):
            if n:
                ax.annotate(f"{round(rate * n)}/{int(n)}", (x, rate), ha="center", va="bottom")
        ax.set_ylim(0, 1.1)
        ax.set_ylabel("success rate")
    ax.set_xticks(positions, labels, rotation=30 if len(labels) > 6 else 0)
    ax.set_xlabel(name)


def _map(
    fig: Any,
    ax: Any,
    rows: Sequence[dict[str, Any]],
    names: Sequence[str],
    success: str | None,
    metric: str | None,
) -> None:
    x_labels, x_index = axis_labels([r.get(f"param.{names[0]}") for r in rows])
    y_labels, y_index = axis_labels([r.get(f"param.{names[1]}") for r in rows])
    cells = [y * len(x_labels) + x for x, y in zip(x_index, y_index, strict=True)]
    mean, count = _cell_stats(rows, cells, success, metric, len(x_labels) * len(y_labels))
    grid = mean.reshape(len(y_labels), len(x_labels))
    image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis" if metric else "RdYlGn",
                      vmin=None if metric else 0.0, vmax=None if metric else 1.0)  # fmt: skip
    fig.colorbar(image, ax=ax, label=metric or "success rate")
    for cell, n in enumerate(count):
        if n:
            y, x = divmod(cell, len(x_labels))
            text = f"{mean[cell]:.3g}" if metric else f"{round(mean[cell] * n)}/{int(n)}"
            ax.annotate(text, (x, y), ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(x_labels)), x_labels, rotation=30 if len(x_labels) > 6 else 0)
    ax.set_yticks(range(len(y_labels)), y_labels)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])


def _single(
    ax: Any, rows: Sequence[dict[str, Any]], success: str | None, metric: str | None
) -> None:
    """No parameter varies (a sweep over seeds only): one bar, or the metric per seed."""
    if metric:
        ax.plot([r["seed"] for r in rows], _values(rows, metric), "o")
        ax.set_xlabel("seed")
        ax.set_ylabel(metric)
        return
    rate = sum(succeeded(r, success) for r in rows) / len(rows)
    ax.bar([0], [rate], color="tab:green")
    ax.set_xticks([0], ["all trials"])
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("success rate")


def _reasons(ax: Any, rows: Sequence[dict[str, Any]], success: str | None) -> None:
    counts = Counter(r for r in (failure_reason(row, success) for row in rows) if r)
    ax.set_title("why trials did not succeed")
    if not counts:
        ax.text(0.5, 0.5, "every trial succeeded", ha="center", va="center")
        ax.set_axis_off()
        return
    labels, values = zip(*counts.most_common(10), strict=True)
    ax.barh(range(len(labels)), values, color="tab:red")
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("trials")
