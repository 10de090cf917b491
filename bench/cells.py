"""The dynamic splitter on 1M and 10M positions, beside an in-memory numpy/scipy reference.

    .venv/bin/python bench/cells.py [--sizes 1000000 10000000] [--n-max 10000] [--workers 2]

Positions are an urban/rural mixture like a street-view scrape (the paper's §3): sample
points 80 m apart with 12 images each, dense in a few dozen towns of different sizes and
sparse in the countryside between them, over a 150 x 150 km region in UTM 33N. They are
generated with numpy, chunk by chunk, and loaded with COPY into a fresh database on an
embedded cluster in /tmp (the load is not timed).

Each phase runs in its own process so that its peak memory (VmHWM) is its own: the SQL
splitter never holds the positions; the reference holds all of them plus a kd-tree. The
reference splits the same root circle by the same rules (counts from the kd-tree, member
lists only for the cells kept), and its cells are compared with the SQL splitter's.
"""

import argparse
import multiprocessing as mp
import resource
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

LON0, LAT0 = 14.5, 56.0
EXTENT_M = 150_000.0
SPACING_M = 80.0
HEADINGS = 12
URBAN_SHARE = 0.7
TOWNS = 40
CHUNK_POINTS = 50_000


def town_layout(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng([seed, 0])
    centres = rng.uniform(-EXTENT_M / 2 * 0.9, EXTENT_M / 2 * 0.9, (TOWNS, 2))
    radii = np.clip(rng.lognormal(np.log(1500), 0.7, TOWNS), 400, 9000)
    weights = radii**2 / np.sum(radii**2)
    return centres, radii, weights


def sample_points(n_points: int, seed: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Sample points (x, y in metres around the origin), in chunks."""
    centres, radii, weights = town_layout(seed)
    for k, start in enumerate(range(0, n_points, CHUNK_POINTS)):
        n = min(CHUNK_POINTS, n_points - start)
        rng = np.random.default_rng([seed, 1, k])
        urban = rng.uniform(size=n) < URBAN_SHARE
        town = rng.choice(TOWNS, size=n, p=weights)
        r = radii[town] * np.sqrt(rng.uniform(size=n))
        a = rng.uniform(0, 2 * np.pi, n)
        x = np.where(urban, centres[town, 0] + r * np.cos(a), rng.uniform(-1, 1, n) * EXTENT_M / 2)
        y = np.where(urban, centres[town, 1] + r * np.sin(a), rng.uniform(-1, 1, n) * EXTENT_M / 2)
        yield np.round(x / SPACING_M) * SPACING_M, np.round(y / SPACING_M) * SPACING_M


def load(url: str, name: str, n_images: int, seed: int) -> float:
    """COPY ``n_images`` positions into a new collection; returns seconds."""
    import psycopg

    t = time.perf_counter()
    n_points = -(-n_images // HEADINGS)
    with psycopg.connect(url) as conn:
        cid = conn.execute(
            "INSERT INTO collections (name, srid) VALUES (%s, 32633) RETURNING id", (name,)
        ).fetchone()[0]
        conn.execute("DROP INDEX ix_images_geom")  # rebuilt once after the load: faster
        conn.execute("DROP INDEX ix_images_geom_wgs84")
        written = 0
        with conn.cursor().copy(
            "COPY images (collection_id, source_path, geom_wgs84) FROM STDIN"
        ) as cp:
            for x, y in sample_points(n_points, seed):
                lon = LON0 + x / (111_320.0 * np.cos(np.radians(LAT0)))
                lat = LAT0 + y / 110_574.0
                rows = []
                for p, (lo, la) in enumerate(zip(lon.tolist(), lat.tolist(), strict=True)):
                    where = f"\tSRID=4326;POINT({lo:.7f} {la:.7f})\n"
                    for h in range(HEADINGS):
                        if written >= n_images:
                            break
                        rows.append(f"{cid}\tp{p}_h{h}{where}")
                        written += 1
                cp.write("".join(rows))
        conn.execute("SET maintenance_work_mem = '1GB'")
        conn.execute("CREATE INDEX ix_images_geom ON images USING gist (geom)")
        conn.execute("CREATE INDEX ix_images_geom_wgs84 ON images USING gist (geom_wgs84)")
        conn.commit()
        conn.autocommit = True
        conn.execute("VACUUM ANALYZE images")
    return time.perf_counter() - t


def peak_mib() -> float:
    """Peak resident memory of this process (VmHWM: unlike ru_maxrss, not inherited from the
    parent across fork + exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_sql(url: str, name: str, n_max: int, workers: int, out: Any) -> None:
    from geolocate.cells import DynamicOptions, build_dynamic, cell_stats
    from geolocate.database import make_engine, parse_url
    from geolocate.workspace import Workspace

    engine = make_engine(parse_url(url))
    t = time.perf_counter()
    report = build_dynamic(
        Workspace(engine, Path("/nonexistent"), name),
        DynamicOptions(n_max=n_max, connections=workers),
        overwrite=True,
    )
    wall = time.perf_counter() - t
    stats = cell_stats(engine, name)
    out.put(
        {
            "wall_s": wall,
            "peak_mib": peak_mib(),
            "phases": report.seconds,
            "n_cells": report.n_cells,
            "min_radius_m": report.min_radius_m,
            "max_radius_m": report.max_radius_m,
            "max_depth": report.max_depth,
            "rho": stats["rho"],
            "memberships": stats["n_images"]["total_memberships"],
        }
    )


def run_reference(url: str, name: str, n_max: int, out: Any) -> None:
    import psycopg

    from geolocate.cells.geometry import reference_split

    with psycopg.connect(url) as conn:
        root = conn.execute(
            "SELECT (params->'root'->>'x')::float8, (params->'root'->>'y')::float8, "
            "(params->'root'->>'radius_m')::float8 FROM cell_sets s JOIN collections c "
            "ON c.id = s.collection_id WHERE c.name = %s ORDER BY version DESC LIMIT 1",
            (name,),
        ).fetchone()
        sql_cells = {
            (round(r * 1000), round(x * 10), round(y * 10)): n
            for x, y, r, n in conn.execute(
                "SELECT ST_X(centre), ST_Y(centre), radius_m, n_images FROM cell_stats "
                "WHERE collection = %s",
                (name,),
            )
        }
        t_read = time.perf_counter()
        n = conn.execute(
            "SELECT count(*) FROM images i JOIN collections c ON c.id = i.collection_id "
            "WHERE c.name = %s",
            (name,),
        ).fetchone()[0]
        x = np.empty(n)
        y = np.empty(n)
        with conn.cursor().copy(
            "COPY (SELECT ST_X(geom), ST_Y(geom) FROM images i JOIN collections c "
            f"ON c.id = i.collection_id WHERE c.name = '{name}') TO STDOUT (FORMAT BINARY)"
        ) as cp:
            cp.set_types(["float8", "float8"])
            for k, (a, b) in enumerate(cp.rows()):
                x[k] = a
                y[k] = b
        read_s = time.perf_counter() - t_read
    t = time.perf_counter()
    cells = reference_split(x, y, root, n_max=n_max, min_radius=25.0, exact_counts=False)
    wall = time.perf_counter() - t
    ref = {
        (round(c.radius * 1000), round(c.x * 10), round(c.y * 10)): len(c.members) for c in cells
    }
    out.put(
        {
            "wall_s": wall,
            "read_s": read_s,
            "peak_mib": peak_mib(),
            "n_cells": len(cells),
            "same_cells": ref == sql_cells,
            "differing": len(set(ref.items()) ^ set(sql_cells.items())),
        }
    )


def in_child(target: Any, *args: Any) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=target, args=(*args, q))
    p.start()
    result = q.get()
    p.join()
    return dict(result)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000_000, 10_000_000])
    parser.add_argument("--n-max", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-reference", action="store_true")
    parser.add_argument("--keep", action="store_true", help="Keep the cluster folder.")
    args = parser.parse_args()

    from geolocate.config import Settings
    from geolocate.database import open_catalogue
    from geolocate.embedded import EmbeddedCluster

    root = Path(tempfile.mkdtemp(prefix="glbc-", dir="/tmp"))
    root.chmod(0o755)
    cluster = EmbeddedCluster(root)
    try:
        open_catalogue(Settings(data_dir=root)).dispose()
        url = cluster.url()
        for size in args.sizes:
            name = f"bench{size}"
            load_s = load(url, name, size, args.seed)
            points = size // HEADINGS
            print(f"\n{size:,} positions ({points:,} sample points), loaded in {load_s:.0f} s")
            sql = in_child(run_sql, url, name, args.n_max, args.workers)
            phases = ", ".join(f"{k} {v:.1f}" for k, v in sql["phases"].items())
            print(
                f"  SQL splitter:  {sql['wall_s']:6.1f} s  peak {sql['peak_mib']:6.0f} MiB  "
                f"{sql['n_cells']:,} cells, radius {sql['min_radius_m']:,.0f} .. "
                f"{sql['max_radius_m']:,.0f} m, depth {sql['max_depth']}, rho {sql['rho']:.4f}, "
                f"{sql['memberships']:,} memberships  ({phases} s)"
            )
            if args.no_reference:
                continue
            ref = in_child(run_reference, url, name, args.n_max)
            print(
                f"  reference:     {ref['wall_s']:6.1f} s  peak {ref['peak_mib']:6.0f} MiB  "
                f"{ref['n_cells']:,} cells (positions read in {ref['read_s']:.1f} s, not timed); "
                f"same cells and sizes as SQL: {ref['same_cells']} ({ref['differing']} differ)"
            )
            print(f"  ratio SQL / reference: {sql['wall_s'] / ref['wall_s']:.2f}")
    finally:
        cluster.stop()
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
