"""PNGs of a run's confidence and coverage sections (:mod:`geolocate.evaluate.forecast`).

Drawn from the summary alone, so a stored run draws them the same:

- ``reliability.png``: mean confidence against the share right in each bin, for the
  calibrated score and today's curve (a calibrated score lies on the diagonal), beside
  their coverage-precision curves;
- ``nearest_db.png``: the distribution of the distance from each query to the nearest
  database photo, with the answerable radius marked.
"""

from pathlib import Path
from typing import Any

from geolocate.evaluate.plots import _folder, _pyplot, _save

NAMES = {"calibrated": "calibrated confidence", "curve": "inlier-lead curve"}


def write_forecast_plots(extra: dict[str, Any], within_m: float, folder: Path) -> list[Path]:
    """The PNGs the run's sections allow (none for a run stored before they existed)."""
    written = []
    conf, cov = extra.get("confidence"), extra.get("coverage")
    if conf or cov:
        _folder(folder)
    plt = _pyplot()
    if conf:
        fig, (rel, cp) = plt.subplots(1, 2, figsize=(11, 4.5))
        rel.plot([0, 1], [0, 1], color="grey", linestyle=":", label="perfectly calibrated")
        for key, name in NAMES.items():
            s = conf.get(key)
            if not s:
                continue
            bins = [b for b in s["bins"] if b["n"]]
            ece = "-" if s["ece"] is None else f"{s['ece']:.3f}"
            (line,) = rel.plot(
                [b["mean_confidence"] for b in bins],
                [b["observed"] for b in bins],
                marker="o",
                label=f"{name} (ECE {ece})",
            )
            for b in bins:
                rel.annotate(str(b["n"]), (b["mean_confidence"], b["observed"]), fontsize=7,
                             textcoords="offset points", xytext=(3, -9))  # fmt: skip
            curve = s["coverage_curve"]
            cp.plot([100 * c for _, c, _ in curve], [100 * p for _, _, p in curve], marker="o",
                    markersize=3, color=line.get_color(), label=name)  # fmt: skip
            cp.plot([100 * s["answered"]], [100 * (s["answered_precision"] or 0)], marker="*",
                    markersize=12, color=line.get_color(),
                    label=f"{name}: known at >= {s['threshold']:.2f}")  # fmt: skip
        rel.set_xlim(0, 1)
        rel.set_ylim(0, 1.05)
        rel.set_xlabel("confidence (bin mean; labels: answers in the bin)")
        rel.set_ylabel(f"share within {within_m:g} m")
        rel.set_title("reliability")
        rel.grid(alpha=0.3)
        rel.legend(fontsize="small")
        cp.set_xlim(0, 100)
        cp.set_ylim(0, 105)
        cp.set_xlabel("% of queries answered")
        cp.set_ylabel(f"% of answers within {within_m:g} m")
        cp.set_title("precision against coverage")
        cp.grid(alpha=0.3)
        cp.legend(fontsize="small")
        written.append(_save(plt, fig, folder / "reliability.png"))
    if cov and any(d is not None for d in cov["nearest_m"]):
        near = sorted(d for d in cov["nearest_m"] if d is not None)
        fig, ax = plt.subplots(figsize=(6, 4.5))
        ax.step(near, [100 * (i + 1) / len(cov["nearest_m"]) for i in range(len(near))],
                where="post")  # fmt: skip
        ax.axvline(cov["answerable_m"], color="grey", linestyle=":",
                   label=f"answerable: within {cov['answerable_m']:g} m "
                   f"({cov['n_answerable']} of {len(cov['nearest_m'])})")  # fmt: skip
        ax.set_xscale("symlog", linthresh=10)
        ax.set_xlim(0, max(near[-1], cov["answerable_m"]) * 1.1)
        ax.set_ylim(0, 105)
        ax.set_xlabel("metres from the query to the nearest database photo")
        ax.set_ylabel("% of queries")
        ax.set_title("coverage of the database")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
        written.append(_save(plt, fig, folder / "nearest_db.png"))
    return written
