"""How photo-like the synthetic city is under SIFT + fundamental-matrix RANSAC.

    PYTHONPATH=. .venv/bin/python bench/synth_realism.py [--pairs 30] [--data ../shared/data]

The measure of the shared data README: OpenCV SIFT (4000 keypoints), ratio test 0.8,
cv2.findFundamentalMat with USAC_MAGSAC at 1.5 px; inliers per pair. Prints median and
quartiles for real Lund pairs 0-10 m apart (photos at their 1024 px long side), synthetic
views of one facade from points 4 m apart (640x640 database images, and the same views at
1024x768 like the phone photos), and database views more than 500 m apart that share no
facade design.
"""

import argparse
import csv
import dataclasses
import itertools
import math
from pathlib import Path

import cv2
import numpy as np

from geolocate.synth.city import CityParams
from geolocate.synth.realism import far_pairs, inliers, near_pairs, pair_inliers, sift


def lund(data: Path) -> list[int]:
    root = data / "lund"
    with (root / "manifest.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    feats = {}
    out = []
    for a, b in itertools.combinations(rows, 2):
        lat = math.radians(float(a["lat"]))
        dy = math.radians(float(a["lat"]) - float(b["lat"])) * 6_371_008.8
        dx = math.radians(float(a["lon"]) - float(b["lon"])) * 6_371_008.8 * math.cos(lat)
        if math.hypot(dx, dy) > 10.0:
            continue
        for r in (a, b):
            if r["path"] not in feats:
                gray = cv2.imread(str(root / r["path"]), cv2.IMREAD_GRAYSCALE)
                feats[r["path"]] = sift(gray, long_side=1024)
        out.append(inliers(feats[a["path"]], feats[b["path"]]))
    return out


def summary(name: str, values: list[int]) -> None:
    if not values:
        print(f"{name:46} (no pairs)")
        return
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    print(f"{name:46} n={len(values):3}  median {med:6.1f}  quartiles {q1:6.1f} .. {q3:6.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", type=int, default=30)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--data", type=Path, default=Path(__file__).parents[2] / "shared" / "data")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if (args.data / "lund" / "manifest.csv").exists():
        summary("Lund, real, pairs 0-10 m apart", lund(args.data))
    else:
        print(f"no Lund photos under {args.data}: real pairs skipped")
    world = CityParams(images=2400, seed=args.seed).world()
    near = near_pairs(world, args.pairs)
    summary("synthetic, same facade 4 m apart, 640x640", pair_inliers(world, near))
    big = [tuple(dataclasses.replace(c, width=1024, height=768) for c in p) for p in near]
    summary("synthetic, same facade 4 m apart, 1024x768", pair_inliers(world, big))  # type: ignore[arg-type]
    far = far_pairs(world, args.pairs * 2)
    summary("synthetic, >500 m apart, distinct facades", pair_inliers(world, far, distinct=True))
    summary("synthetic, >500 m apart, any facades", pair_inliers(world, far))


if __name__ == "__main__":
    main()
