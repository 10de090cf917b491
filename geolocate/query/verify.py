"""Verify pooled candidates once each, best-voted first, stopping when the rest cannot matter.

The paper verifies each cell's candidates, then pools (an image keeps its best score over
the cells that found it). Overlapping cells make that verify the same image once per cell.
Here the candidates are pooled first — an image's votes are its best cell's votes (pooling
is max) — and each image is verified once, with that cell's correspondences.

Inliers never exceed votes (they are a subset of the filtered correspondences), so the
candidates are taken in order of votes and verification stops before a candidate whose
votes cannot change the answer: fewer than ``min_inliers`` (it could be no result), or —
once ``top`` results are known — fewer than the ``top``-th best inliers and no more than
the best rival's (it could neither enter the ranked list nor change the confidence).
Candidates are verified in fixed-size waves (on threads: OpenCV releases the GIL), and the
rule is checked between waves, so which images get verified does not depend on the number
of threads.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from geolocate.catalogue.images import Place
from geolocate.query.match import CellVotes, ImageMatch, MatchParams, verify

Mapper = Callable[[Callable[["Candidate"], ImageMatch], list["Candidate"]], list[ImageMatch]]
"""``map``-like over a list: on a thread pool, or in turn."""


def in_turn(fn: Callable[["Candidate"], ImageMatch], items: list["Candidate"]) -> list[ImageMatch]:
    return [fn(item) for item in items]


@dataclass(frozen=True)
class Candidate:
    """An image found by one or more cells; verified with its best cell's correspondences."""

    image_id: int
    votes: int  # its most votes in any cell
    cell_id: int  # the cell that gave them (the lowest id on ties)
    cells: list[int]  # every cell that offered it, ascending


@dataclass(frozen=True)
class StopRule:
    top: int  # ranked results the caller keeps
    min_inliers: int  # fewer and an image is no result
    consistent_m: float  # a rival lies further than this from the top result
    wave: int = 8  # candidates verified between two checks of the rule
    exhaustive: bool = False  # verify every candidate (the evaluation's ablation)


def pool_candidates(searched: dict[int, CellVotes]) -> list[Candidate]:
    """Every image a cell offered for verification, most votes first (ties by id)."""
    best: dict[int, tuple[int, int]] = {}  # image -> (votes, cell)
    cells: dict[int, list[int]] = {}
    for cell_id in sorted(searched):
        for image_id, votes in searched[cell_id].candidates:
            cells.setdefault(image_id, []).append(cell_id)
            if image_id not in best or votes > best[image_id][0]:
                best[image_id] = (votes, cell_id)
    found = [Candidate(i, v, c, cells[i]) for i, (v, c) in best.items()]
    found.sort(key=lambda c: (-c.votes, c.image_id))
    return found


def verify_pooled(
    query: np.ndarray,
    candidates: list[Candidate],
    searched: dict[int, CellVotes],
    places: dict[int, Place],
    params: MatchParams,
    rule: StopRule,
    mapper: Mapper = in_turn,
) -> tuple[list[tuple[Candidate, ImageMatch]], int]:
    """The verified candidates (with at least ``min_inliers``) in the order verified, and
    how many candidates were verified.

    ``places`` must hold every candidate; results outside the prior (``in_prior`` false)
    are verified only when the rule is exhaustive, since the post-filter drops them.
    """
    todo = [
        c
        for c in candidates
        if c.votes >= rule.min_inliers and (rule.exhaustive or places[c.image_id].in_prior)
    ]

    def one(c: Candidate) -> ImageMatch:
        cell = searched[c.cell_id]
        return verify(query, cell.corr, [(c.image_id, c.votes)], params)[0]

    done: list[tuple[Candidate, ImageMatch]] = []
    at = 0
    while at < len(todo):
        if not rule.exhaustive and _settled(done, todo[at].votes, places, rule):
            break
        wave = todo[at : at + rule.wave]
        at += len(wave)
        for c, m in zip(wave, mapper(one, wave), strict=True):
            if m.inliers >= rule.min_inliers:
                done.append((c, m))
    return done, at


def _settled(
    done: list[tuple[Candidate, ImageMatch]],
    next_votes: int,
    places: dict[int, Place],
    rule: StopRule,
) -> bool:
    """True when no candidate with ``next_votes`` (or fewer) can change the answer."""
    if len(done) < rule.top:
        return False
    scores = sorted((m.inliers for _, m in done), reverse=True)
    if next_votes >= scores[rule.top - 1]:
        return False  # could still enter the ranked list
    top = max(done, key=lambda cm: (cm[1].inliers, cm[1].votes, -cm[1].image_id))[1]
    t = places[top.image_id]
    rival = max(
        (
            m.inliers
            for _, m in done
            if math.hypot(places[m.image_id].x - t.x, places[m.image_id].y - t.y)
            > rule.consistent_m
        ),
        default=0,
    )
    return next_votes <= rival
