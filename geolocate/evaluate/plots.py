"""PNG figures of evaluation runs: recall within X m against k (the cell paper's Fig. 10),
precision@k, and precision against coverage as the confidence threshold moves.

Each curve carries its 95% Wilson interval as a shaded band, so two curves whose bands
overlap widely are not told apart by these queries. The y axis runs to 105% and every
curve has markers, so a curve at 100% stays visible above the frame's edge.
"""

from pathlib import Path
from typing import Any

import numpy as np

from geolocate.errors import ConfigError
from geolocate.evaluate.intervals import wilson
from geolocate.evaluate.metrics import Outcome, coverage_curve, precision_at, recall_at
from geolocate.words import plural

Y_TOP = 105


def _queries(n: int) -> str:
    return plural(n, "query", "queries")


BAND_ALPHA = 0.18


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _folder(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the plot folder {folder} ({exc.strerror})") from None


def prior_legend(prior_label: str) -> str:
    """A run's prior as a legend says it: ``none`` -> "no prior", ``truth:200`` -> "prior 200 m"."""
    if prior_label == "none":
        return "no prior"
    kind, _, radius = prior_label.partition(":")
    return f"prior {radius} m" if kind == "truth" and radius else prior_label


def _band(shares: list[float], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper 95% Wilson bounds (in %) of each share of ``n`` queries."""
    bounds = [wilson(round(s * n), n) for s in shares]
    low = np.array([100 * b.low if b else np.nan for b in bounds])
    high = np.array([100 * b.high if b else np.nan for b in bounds])
    return low, high


def _curve(ax: Any, x: list[float], shares: list[float], n: int, label: str, **style: Any) -> None:
    (line,) = ax.plot(x, [100 * s for s in shares], marker="o", markersize=3, label=label, **style)
    low, high = _band(shares, n)
    ax.fill_between(x, low, high, color=line.get_color(), alpha=BAND_ALPHA, linewidth=0)


def k_axis(ax: Any, max_k: int) -> None:
    """k on a log scale: the ranks that matter most (1 to 10) get most of the width."""
    ax.set_xscale("log")
    ax.set_xlim(1, max_k)
    ticks = [t for t in (1, 2, 5, 10, 20, 50, 100, 200, 500) if t <= max_k]
    ax.set_xticks(ticks, [str(t) for t in ticks])
    ax.minorticks_off()


def _frame(ax: Any, title: str, xlabel: str, ylabel: str) -> None:
    ax.set_ylim(0, Y_TOP)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(title="shaded: 95% interval", fontsize="small", title_fontsize="small")
    ax.set_title(title)


def write_plots(
    runs: dict[str, list[Outcome]], within_m: float, max_k: int, folder: Path
) -> list[Path]:
    """``recall_at_k.png``, ``coverage.png`` and (with known matches) ``precision_at_k.png``.

    ``runs`` maps a label (e.g. "no prior", "prior 200 m") to its outcomes; each is a curve.
    """
    _folder(folder)
    plt = _pyplot()
    ks = list(range(1, max_k + 1))
    written = []

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, outcomes in runs.items():
        shares = [recall_at(outcomes, k, within_m) for k in ks]
        _curve(
            ax, [float(k) for k in ks], shares, len(outcomes), f"{label}, {_queries(len(outcomes))}"
        )
    k_axis(ax, max_k)
    _frame(
        ax,
        f"recall within {within_m:g} m against k",
        "top k images considered",
        f"% of queries with a result within {within_m:g} m",
    )
    written.append(_save(plt, fig, folder / "recall_at_k.png"))

    with_matches = {label: o for label, o in runs.items() if precision_at(o, 1) is not None}
    if with_matches:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for label, outcomes in with_matches.items():
            n = sum(1 for o in outcomes if o.matches_known)
            shares = [precision_at(outcomes, k) or 0.0 for k in ks]
            _curve(ax, [float(k) for k in ks], shares, n, f"{label}, {_queries(n)}")
        k_axis(ax, max_k)
        _frame(
            ax,
            "precision@k",
            "top k images considered",
            "% of queries with a true match in the top k",
        )
        written.append(_save(plt, fig, folder / "precision_at_k.png"))

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for label, outcomes in runs.items():
        curve = coverage_curve(outcomes, within_m)
        if not curve:
            continue
        coverage = [100 * c for _, c, _ in curve]
        precision = [p for _, _, p in curve]
        # the precision at a threshold is a share of the queries answered there
        answered = [round(c * len(outcomes)) for _, c, _ in curve]
        (line,) = ax.plot(
            coverage,
            [100 * p for p in precision],
            marker="o",
            markersize=3,
            label=f"{label}, {_queries(len(outcomes))}",
        )
        bounds = [wilson(round(p * a), a) for p, a in zip(precision, answered, strict=True)]
        ax.fill_between(
            coverage,
            [100 * b.low if b else np.nan for b in bounds],
            [100 * b.high if b else np.nan for b in bounds],
            color=line.get_color(),
            alpha=BAND_ALPHA,
            linewidth=0,
        )
    ax.set_xlim(0, 100)
    _frame(
        ax,
        "precision against coverage, as the confidence threshold falls",
        "% of queries answered (confidence at or above the threshold)",
        f"% of answers within {within_m:g} m",
    )
    written.append(_save(plt, fig, folder / "coverage.png"))
    return written


def _save(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
