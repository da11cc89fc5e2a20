"""Figure of an estimator score table (:func:`flexarm.estimators.score`): tcp RMSE per estimator.

matplotlib is imported only when a figure is drawn, and never through pyplot (no global state,
no GUI backend): the figure is a plain :class:`matplotlib.figure.Figure`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from .errors import InputFileError

__all__ = ["score_plot"]


def score_plot(table: Sequence[dict[str, object]], *, out: str | os.PathLike | None = None):  # noqa: ANN201
    """Bar chart of the tcp RMSE: one panel per scenario, paths grouped, one bar per estimator.

    Parameters
    ----------
    table : sequence of dict
        Rows with keys ``estimator``, ``scenario``, ``path``, ``rmse_mm`` (and ``max_mm``,
        drawn as a tick above each bar), as returned by :func:`flexarm.estimators.score`.
    out : path, optional
        Also save the figure there (format from the extension, PNG if none), atomically.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    rows = list(table)
    if not rows:
        raise ValueError("score_plot: the table is empty")
    names = list(dict.fromkeys(str(r["estimator"]) for r in rows))
    scenarios = list(dict.fromkeys(str(r["scenario"]) for r in rows))
    paths = list(dict.fromkeys(str(r["path"]) for r in rows))
    cell = {(str(r["scenario"]), str(r["path"]), str(r["estimator"])): r for r in rows}

    fig = Figure(figsize=(2.2 + 2.4 * len(scenarios), 4.2), layout="constrained")
    axes = fig.subplots(1, len(scenarios), sharey=True, squeeze=False)[0]
    width = 0.8 / len(names)
    colours = [f"C{i}" for i in range(len(names))]
    for ax, sc in zip(axes, scenarios):
        for i, (name, colour) in enumerate(zip(names, colours)):
            xs, rmse, peak = [], [], []
            for j, p in enumerate(paths):
                r = cell.get((sc, p, name))
                if r is None:
                    continue
                xs.append(j - 0.4 + (i + 0.5) * width)
                rmse.append(float(r["rmse_mm"]) * 1e3)
                peak.append(float(r.get("max_mm", float("nan"))) * 1e3)
            ax.bar(xs, rmse, width=width * 0.9, color=colour, label=name if ax is axes[0] else None)
            ax.plot(xs, peak, linestyle="none", marker="_", markersize=8, color=colour)
        ax.set_title(sc)
        ax.set_xticks(range(len(paths)), [f"path {p}" for p in paths])
        ax.set_yscale("log")
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[0].set_ylabel("tcp error [um]: RMSE (bars), max (ticks)")
    fig.legend(loc="outside upper center", ncols=len(names), frameon=False)
    if out is not None:
        _save(fig, out)
    return fig


def _save(fig, out: str | os.PathLike) -> None:  # noqa: ANN001
    from .io import atomic_path

    fmt = Path(out).suffix.lstrip(".").lower() or "png"
    supported = fig.canvas.get_supported_filetypes()
    if fmt not in supported:
        raise InputFileError(f"{out}: cannot draw a figure as {fmt!r}; accepted: {', '.join(sorted(supported))}")
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format=fmt, dpi=120)
