"""The figure of bench/kdtrees.py: the kd-tree paper's Figs. 4, 5, 6 and 8 (centre)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from kdtrees_arms import Row


def _value(arm: str, key: str) -> float:
    """The number after ``key=`` in an arm's name ("dkdt M=8 S_t=12" -> 12 for S_t)."""
    part = next(p for p in arm.split() if p.startswith(key + "="))
    return float(part.split("=", 1)[1])


def plot(res: dict[str, list[Row]], path: Path, conditions: str) -> None:
    fig, ax = plt.subplots(2, 4, figsize=(19, 8.5))
    colours = {"ikdt": "tab:blue", "dkdt": "tab:red"}

    f4 = res["fig4"]
    st = [_value(r.arm, "S_t") for r in f4]
    ax[0, 0].plot(st, [r.precision_at_1 for r in f4], "o-", color=colours["dkdt"])
    ax[0, 0].set(title="Fig. 4: S_t (DKdt)", xlabel="S_t (descriptor units)",
                 ylabel="precision@1")  # fmt: skip
    twin = ax[0, 0].twinx()
    twin.plot(st, [r.leaves_per_feature for r in f4], "s--", color="grey")
    twin.set_ylabel("leaves per feature (dashed)")

    for placement in ("ikdt", "dkdt"):
        rows = [r for r in res["fig5"] if r.arm.startswith(placement)]
        b = [_value(r.arm, "B") for r in rows]
        c = colours[placement]
        ax[0, 1].plot(b, [r.precision_at_1 for r in rows], "o-", color=c, label=placement)
        ax[0, 2].plot(b, [r.cpu_ms_per_query for r in rows], "o-", color=c, label=placement)
        rows = [r for r in res["fig6"] if r.arm.startswith(placement)]
        m = [_value(r.arm, "M") for r in rows]
        ax[1, 0].plot(m, [r.precision_at_1 for r in rows], "o-", color=c, label=placement)
        ax[1, 1].plot(m, [r.kb_shipped_per_query for r in rows], "o-", color=c, label=placement)
        ax[1, 2].plot(m, [r.throughput_qps for r in rows], "o-", color=c, label=placement)
    ax[0, 1].set(title="Fig. 5: budget B", xlabel="B (checks per feature)", ylabel="precision@1")
    ax[0, 2].set(title="Fig. 5: search CPU", xlabel="B (checks per feature)",
                 ylabel="CPU ms per query, summed over workers")  # fmt: skip
    ax[1, 0].set(title="Fig. 6: machines M", xlabel="M (partitions)", ylabel="precision@1")
    ax[1, 1].set(title="Fig. 6: features shipped", xlabel="M (partitions)",
                 ylabel="KB of descriptors sent per query")  # fmt: skip
    ax[1, 2].set(title="Fig. 6 / 8: throughput", xlabel="M (partitions)", ylabel="queries/s")
    roots = res["fig8"]
    labels = [str(int(_value(r.arm, "roots"))) for r in roots]
    ax[0, 3].bar(labels, [r.throughput_qps for r in roots], color=colours["dkdt"])
    ax[0, 3].set(title="Fig. 8 centre: DKdt root replicas", xlabel="root processes",
                 ylabel="queries/s")  # fmt: skip
    cells = res["cells"]
    ax[1, 3].bar([r.arm.replace("cells, ", "") for r in cells],
                 [r.throughput_qps for r in cells], color="tab:green")  # fmt: skip
    ax[1, 3].set(title="Cells placement (same answers)", ylabel="queries/s")
    for a in ax.flat:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend()
    for a in (ax[0, 1], ax[0, 2], ax[1, 0], ax[1, 1], ax[1, 2]):
        a.set_xscale("log", base=2)
    fig.suptitle(f"IKdt vs DKdt on this machine: {conditions}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
