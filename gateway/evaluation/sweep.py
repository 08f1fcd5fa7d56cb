"""``auvgw sweep``: every cell of a grid planned and evaluated as a Dask task, results kept per cell.

Sweeps outgrow one machine (d_max x eta x coverage target x lane overlap x
seeds x scenarios, 500 runs a cell), so the cells run on ``dask.distributed``:
a ``LocalCluster`` of worker processes on this machine by default (bound to
127.0.0.1), or any scheduler the user names (``tcp://HOST:8786``). The driver
submits the cells not yet done and takes each result as it arrives
(``as_completed``), so progress shows as cells finish and a cell that fails
(a bad grid value, a plan that cannot be made) is reported while the others
go on. A worker that dies takes its cell with it and the scheduler runs it
again elsewhere (Dask reschedules the tasks of a lost worker).

Each finished cell is written at once to ``DIR/cells/<cell>.json`` (by a
rename, so a half-written file never counts): rerunning the same sweep into
the same directory skips the cells already there and retries the failed ones.
At the end the cells are joined into one table and its figures
(``sweep_report``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gateway.evaluation import monte_carlo
from gateway.evaluation.sweep_spec import GRID_FIELDS, Cell, SweepSpec
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Override, load_scenario

Progress = Callable[[int, int], None]
# The figures of a cell's row kept in the table (the curves stay out: they are per step).
SCALAR_TYPES = (int, float, str, bool, type(None))


@dataclass(frozen=True, slots=True)
class CellFailure:
    cell: Cell
    error: str


@dataclass
class SweepOutcome:
    cells: int
    skipped: int  # already done in an earlier run
    finished: int  # done in this run
    failures: list[CellFailure] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)


def run_cell(cell: Cell, runs: int, methods: tuple[str, ...], epsilon: float,
             cell_size_m: float) -> list[dict[str, Any]]:
    """Plan the cell's scenario with its grid values and evaluate it: one row per method.

    Runs on a worker: everything it needs comes in its arguments.
    """
    overrides = [Override(f, getattr(cell, key), f"sweep grid {key}") for key, f in GRID_FIELDS.items()
                 if f is not None and getattr(cell, key) is not None]
    scenario = load_scenario(cell.scenario, overrides)
    began = time.perf_counter()
    plan = make_plan(scenario, seed=cell.seed)
    plan_s = time.perf_counter() - began
    delta = monte_carlo.DELTA if cell.required_coverage is None else 1.0 - cell.required_coverage
    rows = []
    for method in methods:
        began = time.perf_counter()
        result = monte_carlo.simulate(plan, method, runs, cell.seed, cell_size_m=cell_size_m)
        row = monte_carlo.metrics_row(result, plan, delta, epsilon)
        rows.append({
            "cell": cell.cell_id, **cell.parameters(), "method": method, "runs": runs,
            "route_km": plan.path_length_m / 1000.0, "lane_spacing_m": plan.lane_spacing_m,
            "plan_time_s": plan_s, "evaluation_time_s": time.perf_counter() - began,
            "concealment": plan.concealment_score, "worker_pid": os.getpid(),
            **{k: v for k, v in row.items() if isinstance(v, SCALAR_TYPES) and k not in ("method", "runs")},
        })
    return rows


def cell_path(out: Path, cell: Cell) -> Path:
    return out / "cells" / f"{cell.cell_id}.json"


def failure_path(out: Path, cell: Cell) -> Path:
    return out / "cells" / f"{cell.cell_id}.failed.txt"


def run_sweep(spec: SweepSpec, out: Path, client: Any, progress: Progress | None = None) -> SweepOutcome:
    """Run the cells of ``spec`` not yet in ``out`` on the Dask ``client``; keep each as it finishes."""
    from dask.distributed import as_completed

    (out / "cells").mkdir(parents=True, exist_ok=True)
    cells = spec.cells()
    todo = [c for c in cells if not cell_path(out, c).exists()]
    outcome = SweepOutcome(cells=len(cells), skipped=len(cells) - len(todo), finished=0)
    futures = {client.submit(run_cell, c, spec.runs, spec.methods, spec.epsilon, spec.cell_size_m,
                             key=f"cell-{c.cell_id}", pure=False): c for c in todo}
    if progress is not None:
        progress(outcome.skipped, len(cells))
    for future in as_completed(futures):  # type: ignore[no-untyped-call]
        cell = futures[future]
        if future.status == "error":
            exc = future.exception()
            message = f"{type(exc).__name__}: {exc}"
            outcome.failures.append(CellFailure(cell, message))
            failure_path(out, cell).write_text(message + "\n")
        else:
            _write_atomically(cell_path(out, cell), json.dumps(future.result(), indent=1))
            failure_path(out, cell).unlink(missing_ok=True)
            outcome.finished += 1
        future.release()
        if progress is not None:
            progress(outcome.skipped + outcome.finished + len(outcome.failures), len(cells))
    for c in cells:
        path = cell_path(out, c)
        if path.exists():
            outcome.rows.extend(json.loads(path.read_text()))
    return outcome


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def cluster_client(scheduler: str | None, workers: int) -> AbstractContextManager[Any]:
    """A Dask client: of the scheduler at ``scheduler``, or of a new LocalCluster of ``workers``
    single-threaded worker processes on 127.0.0.1 (no dashboard), closed with the client."""
    from dask.distributed import Client, LocalCluster

    stack = ExitStack()
    if scheduler is not None:
        client = stack.enter_context(Client(scheduler))  # type: ignore[no-untyped-call]
    else:
        cluster = stack.enter_context(LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, silence_logs=40))
        client = stack.enter_context(Client(cluster))  # type: ignore[no-untyped-call]
    return _Closing(stack, client)


class _Closing(AbstractContextManager[Any]):
    def __init__(self, stack: ExitStack, client: Any) -> None:
        self.stack, self.client = stack, client

    def __enter__(self) -> Any:
        return self.client

    def __exit__(self, *exc: object) -> None:
        self.stack.close()


def sweep_command(spec_path: Path, out: Path, scheduler: str | None, workers: int, show_progress: bool = True) -> int:
    """``auvgw sweep``: read the spec (a bad one: one line, exit 2), run it, write the table and figures.

    Exit 0 when every cell is done, 1 when some failed (rerun to retry them).
    """
    import sys

    from tqdm import tqdm

    from gateway.evaluation.sweep_report import write_figures, write_table
    from gateway.evaluation.sweep_spec import read_sweep_spec
    from protocols.settings import SettingsError

    try:
        spec = read_sweep_spec(spec_path)
        out.mkdir(parents=True, exist_ok=True)
    except SettingsError as exc:
        print(f"auvgw sweep: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"auvgw sweep: argument --out: cannot make directory {str(out)!r}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    bar = tqdm(total=len(spec.cells()), desc="cells", unit="cell", file=sys.stderr, disable=not show_progress)

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.n)

    try:
        with cluster_client(scheduler, workers) as client:
            outcome = run_sweep(spec, out, client, progress)
    finally:
        bar.close()
    paths = write_table(outcome.rows, out) if outcome.rows else []
    figures = write_figures(outcome.rows, spec.swept, out) if outcome.rows else []
    print(f"{outcome.cells} cells: {outcome.finished} run now, {outcome.skipped} done before, "
          f"{len(outcome.failures)} failed")
    for failure in outcome.failures:
        print(f"  failed {failure.cell.cell_id}: {failure.error}")
    if paths:
        print(f"wrote {', '.join(map(str, paths))} and {len(figures)} figures in {out / 'figures'}")
    return 1 if outcome.failures else 0
