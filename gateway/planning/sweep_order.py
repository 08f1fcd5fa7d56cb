"""The order and direction in which the lane pieces are swept: shortest joins, as a small GTSP.

Every piece of coverage (a lane piece, a contour chain) is swept whole, from
either end; between pieces the AUV transits by the shortest obstacle-free
path. Choosing the order and each piece's entry end so the joins are
shortest is a generalised travelling salesman problem with two nodes per
cluster (Bähnemann et al., *Revisiting boustrophedon coverage path planning
as a generalized traveling salesman problem*, 2019). Pieces are few (tens
to a few hundred), so a local search does well: from the cells' zigzag
order, the best of all segment reversals (2-opt: a reversed run of pieces is
swept backwards, each piece from its other end), mirrors (a run in reverse
order, each piece still the same way round: what turns a zigzag's order
round without undoing its turns) and block moves (or-opt:
one to three consecutive pieces moved elsewhere, either way round), each
evaluated for every position at once with numpy, until none shortens the
route. Distances are the visibility graph's (``Transits.distances``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

Point2 = tuple[float, float]
IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

MAX_PASSES = 2000
MIN_GAIN_M = 1e-6
BLOCK_LENGTHS = (1, 2, 3)


def tour_length(order: Sequence[tuple[int, bool]], dist: FloatArray) -> float:
    """Joins of a tour over pieces (``(piece, reversed)``) with ``dist`` over
    [start, end, piece 0's first end, its last end, piece 1's ...]."""
    entry, exit_ = _ends(order)
    points = np.concatenate([[0], np.column_stack([entry, exit_]).ravel(), [1]])
    return float(dist[points[:-1:2], points[1::2]].sum())


def joins_lower_bound(dist: FloatArray) -> float:
    """What no order of the pieces can join them in less than (``dist`` laid out as for ``tour_length``).

    Each piece is swept whole, so each of its two ends meets exactly one join, or the leg from
    the start or to the end. A join is no shorter than the shortest join either of its ends
    could have, so it pays at least half of each; the legs pay in full, so they add their least
    excess over the half an end would otherwise pay. What a route's order leaves above this
    bound is all an order could still gain.
    """
    n = (len(dist) - 2) // 2
    if n == 0:
        return float(dist[0, 1])
    if n == 1:
        return float(min(dist[0, 2] + dist[3, 1], dist[0, 3] + dist[2, 1]))
    owner = np.arange(2 * n) // 2
    between = np.where(owner[:, None] == owner[None, :], np.inf, dist[2:, 2:])
    half = 0.5 * between.min(axis=1)
    return float(half.sum() + (dist[0, 2:] - half).min() + (dist[2:, 1] - half).min())


def _ends(order: Sequence[tuple[int, bool]]) -> tuple[IntArray, IntArray]:
    piece = np.array([p for p, _ in order], dtype=np.int64)
    rev = np.array([r for _, r in order], dtype=bool)
    first, last = 2 + 2 * piece, 3 + 2 * piece
    return np.where(rev, last, first), np.where(rev, first, last)


def improve(order: Sequence[tuple[int, bool]], dist: FloatArray) -> list[tuple[int, bool]]:
    """The tour after 2-opt and or-opt moves until none shortens it by more than ``MIN_GAIN_M``."""
    tour = list(order)
    for _ in range(MAX_PASSES):
        if not (_best_reversal(tour, dist) or _best_block_move(tour, dist)):
            break
    return tour


def _best_reversal(tour: list[tuple[int, bool]], dist: FloatArray) -> bool:
    """Apply the best segment reversal; whether one shortened the tour."""
    n = len(tour)
    entry, exit_ = _ends(tour)
    # exits before position i (the start before the first), entries after j (the end after the last)
    before = np.concatenate([[0], exit_[:-1]])
    after = np.concatenate([entry[1:], [1]])
    # reversing tour[i..j]: before[i] -> exit[j] (now its entry), entry[i] (now an exit) -> after[j]
    gain = (dist[before, entry][:, None] + dist[exit_, after][None, :]
            - dist[before[:, None], exit_[None, :]] - dist[entry[:, None], after[None, :]])
    upper = np.triu(np.ones((n, n), dtype=bool))
    gain = np.where(upper, gain, -np.inf)
    # The same run in reverse order but each piece still the same way round (a zigzag
    # mirrored): every join inside it changes too, summed with prefix sums.
    forward = dist[exit_[:-1], entry[1:]]  # join k -> k+1 now
    backward = dist[exit_[1:], entry[:-1]]  # join k+1 -> k after the mirror
    inner = np.concatenate([[0.0], np.cumsum(backward - forward)])  # inner[j] - inner[i]: joins i..j-1
    mirror = (dist[before, entry][:, None] + dist[exit_, after][None, :]
              - dist[before[:, None], entry[None, :]] - dist[exit_[:, None], after[None, :]]
              - (inner[None, :] - inner[:, None]))
    mirror = np.where(upper & ~np.eye(n, dtype=bool), mirror, -np.inf)
    i, j = np.unravel_index(int(np.argmax(gain)), gain.shape)
    mi, mj = np.unravel_index(int(np.argmax(mirror)), mirror.shape)
    if max(gain[i, j], mirror[mi, mj]) <= MIN_GAIN_M:
        return False
    if gain[i, j] >= mirror[mi, mj]:
        tour[i:j + 1] = [(p, not r) for p, r in reversed(tour[i:j + 1])]
    else:
        tour[mi:mj + 1] = list(reversed(tour[mi:mj + 1]))
    return True


def _best_block_move(tour: list[tuple[int, bool]], dist: FloatArray) -> bool:
    """Apply the best move of a block of consecutive pieces elsewhere (either way round)."""
    n = len(tour)
    entry, exit_ = _ends(tour)
    best: tuple[float, int, int, int, bool] | None = None
    for length in BLOCK_LENGTHS:
        if length >= n:
            break
        starts = np.arange(n - length + 1)
        ends = starts + length - 1
        prev = np.concatenate([[0], exit_])[starts]  # exit before the block (start point for the first)
        nxt = np.concatenate([entry, [1]])[ends + 1]  # entry after it (end point after the last)
        removed = dist[prev, entry[starts]] + dist[exit_[ends], nxt] - dist[prev, nxt]
        # insert between slot k-1 and k (k in 0..n: k-1 = -1 is the start, k = n the end)
        slot_from = np.concatenate([[0], exit_])  # (n+1,)
        slot_to = np.concatenate([entry, [1]])  # (n+1,)
        bridge = dist[slot_from, slot_to]
        for flipped in (False, True):
            first = exit_[ends] if flipped else entry[starts]
            last = entry[starts] if flipped else exit_[ends]
            added = dist[slot_from[None, :], first[:, None]] + dist[last[:, None], slot_to[None, :]] - bridge[None, :]
            gain = removed[:, None] - added
            # slots inside the block or next to it are not moves (or are reversals, tried above)
            k = np.arange(n + 1)[None, :]
            gain = np.where((k >= starts[:, None]) & (k <= ends[:, None] + 1), -np.inf, gain)
            row, col = np.unravel_index(int(np.argmax(gain)), gain.shape)
            if gain[row, col] > MIN_GAIN_M and (best is None or gain[row, col] > best[0]):
                best = (float(gain[row, col]), int(row), length, int(col), flipped)
    if best is None:
        return False
    _, s, length, slot, flipped = best
    block = tour[s:s + length]
    if flipped:
        block = [(p, not r) for p, r in reversed(block)]
    rest = tour[:s] + tour[s + length:]
    at = slot if slot < s else slot - length
    tour[:] = rest[:at] + block + rest[at:]
    return True
