"""PNG figures of evaluation runs: recall within X m against k (the cell paper's Fig. 10),
precision@k, and precision against coverage as the confidence threshold moves."""

from pathlib import Path
from typing import Any

from geolocate.errors import ConfigError
from geolocate.evaluate.metrics import Outcome, coverage_curve, precision_at, recall_at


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
        ax.plot(ks, [100 * recall_at(outcomes, k, within_m) for k in ks], label=label)
    ax.set_xlabel("top k images considered")
    ax.set_ylabel(f"% of queries with a result within {within_m:g} m")
    ax.set_ylim(0, 100)
    ax.set_xlim(1, max_k)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"recall within {within_m:g} m against k")
    written.append(_save(plt, fig, folder / "recall_at_k.png"))

    with_matches = {label: o for label, o in runs.items() if precision_at(o, 1) is not None}
    if with_matches:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for label, outcomes in with_matches.items():
            ax.plot(ks, [100 * (precision_at(outcomes, k) or 0.0) for k in ks], label=label)
        ax.set_xlabel("top k images considered")
        ax.set_ylabel("% of queries with a true match in the top k")
        ax.set_ylim(0, 100)
        ax.set_xlim(1, max_k)
        ax.grid(alpha=0.3)
        ax.legend()
        ax.set_title("precision@k")
        written.append(_save(plt, fig, folder / "precision_at_k.png"))

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for label, outcomes in runs.items():
        curve = coverage_curve(outcomes, within_m)
        if curve:
            ax.plot(
                [100 * c for _, c, _ in curve], [100 * p for _, _, p in curve], ".-", label=label
            )
    ax.set_xlabel("% of queries answered (confidence at or above the threshold)")
    ax.set_ylabel(f"% of answers within {within_m:g} m")
    ax.set_xlim(0, 100)
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("precision against coverage, as the confidence threshold falls")
    written.append(_save(plt, fig, folder / "coverage.png"))
    return written


def _save(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
