"""Options that several commands share, declared once so their names and help agree."""

from typing import Annotated

import typer

Collection = Annotated[str, typer.Option("--collection", "-c", help="Collection name.")]
Checks = Annotated[int, typer.Option("--checks", help="FLANN leaves visited per feature.", min=1)]
MaxDist = Annotated[
    float, typer.Option("--max-dist", help="Squared L2 descriptor distance threshold.")
]
MinConfidence = Annotated[
    float, typer.Option("--min-confidence", help="Below this the place is 'unknown'.")
]
MemoryBudget = Annotated[
    int, typer.Option("--memory-budget", help="MB of cell indexes kept loaded.", min=1)
]
Scheduler = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        help="Run on Dask: local:N (a LocalCluster of N one-thread workers), "
        "tcp://HOST:PORT, or cluster (the one `geolocate cluster start` runs). "
        "Default: GEOLOCATE_DASK_SCHEDULER, else the local process pool.",
        show_default=False,
    ),
]
