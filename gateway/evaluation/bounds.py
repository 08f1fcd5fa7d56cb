"""The Monte Carlo's bounds: every run's poses are held at once, so the runs times the poses must fit in memory.

Apart from the engine, so that the command line's parser checks ``--runs`` without importing it (and the
planner and the filter it brings: most of a second in every ``auvgw`` process, a driver's too).
"""

from __future__ import annotations

MAX_RUNS = 10_000
POSE_RECORD_BYTES = 25  # truth and estimate (float32) and the sonar flag
MAX_RECORD_BYTES = 4 * 2**30


def check_runs(runs: int) -> None:
    if not 1 <= runs <= MAX_RUNS:
        raise ValueError(f"runs is {runs}, must be in [1, {MAX_RUNS}]")
