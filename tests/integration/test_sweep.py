"""``auvgw sweep`` on a 2-worker LocalCluster of processes: cells streamed back, a failing cell
reported while the others finish, a rerun that skips what is done, a killed worker's cell run again."""

from __future__ import annotations

import csv
import ipaddress
import multiprocessing.resource_tracker
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest

from gateway.cli import main
from gateway.evaluation.sweep import SweepOutcome, cell_path, cluster_client, failure_path, run_sweep
from gateway.evaluation.sweep_report import write_figures, write_table
from gateway.evaluation.sweep_spec import SweepSpecError, parse_sweep_spec, read_sweep_spec

pytestmark = pytest.mark.integration

SPEC = """
version = 2
scenarios = ["quick"]
runs = 100
methods = ["proposed"]
[grid]
d_max_m = [20.0, 100.0, 150.0]   # 20 m cannot reach the seabed 30 m below the AUV: those cells fail
eta = [0.8, 0.9]
"""
DEADLINE_S = 120.0


@pytest.fixture
def resource_tracker_stopped() -> Iterator[None]:
    """Dask's worker processes are spawned, which starts multiprocessing's resource tracker: a
    child of this process that lives as long as it does. Stopped after the test (it starts
    again when next needed), so the leftover-process check sees only what the sweep left."""
    yield
    multiprocessing.resource_tracker._resource_tracker._stop()  # type: ignore[attr-defined]


def _addresses_of_children() -> list[str]:
    found = []
    for child in psutil.Process().children(recursive=True):
        try:
            for conn in child.net_connections(kind="inet"):
                found.extend(a.ip for a in (conn.laddr, conn.raddr) if a)
        except psutil.NoSuchProcess:
            continue
    return found


def _wait_for(predicate: object, what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def test_sweep_on_a_local_cluster_streams_cells_keeps_failures_apart_and_survives_a_killed_worker(
        tmp_path: Path, resource_tracker_stopped: None) -> None:
    (tmp_path / "spec.toml").write_text(SPEC)
    spec = read_sweep_spec(tmp_path / "spec.toml")
    out = tmp_path / "out"
    seen: list[tuple[int, int]] = []
    with cluster_client(None, 2) as client:
        workers = client.run(os.getpid)
        assert len(workers) == 2
        assert len(set(workers.values())) == 2 and os.getpid() not in workers.values()  # processes
        addresses = _addresses_of_children()
        assert addresses and all(ipaddress.ip_address(a).is_loopback for a in addresses), addresses

        first = run_sweep(spec, out, client, lambda done, total: seen.append((done, total)))
        assert (first.cells, first.finished, first.skipped, len(first.failures)) == (6, 4, 0, 2)
        assert all("usbl.d_max_m" in f.error for f in first.failures)
        assert all(f.cell.d_max_m == 20.0 for f in first.failures)
        assert all(failure_path(out, f.cell).exists() for f in first.failures)
        assert seen[-1] == (6, 6) and [d for d, _ in seen] == sorted(d for d, _ in seen)  # streamed in order
        assert len(first.rows) == 4 and {r["worker_pid"] for r in first.rows} <= set(workers.values())
        assert all(r["runs"] == 100 and 0.5 < r["covered_once_fraction"] <= 1.0 for r in first.rows)

        again = run_sweep(spec, out, client)  # the done cells are skipped, the failed ones tried again
        assert (again.finished, again.skipped, len(again.failures), len(again.rows)) == (0, 4, 2, 4)

        # a worker killed while it runs a cell: the scheduler runs that cell again on the other
        redo = [c for c in spec.cells() if c.d_max_m == 100.0]
        for c in redo:
            cell_path(out, c).unlink()
        result: list[SweepOutcome] = []
        runner = threading.Thread(target=lambda: result.append(run_sweep(spec, out, client)))
        runner.start()
        busy: dict[str, list[str]] = {}

        def running() -> bool:
            busy.update({w: ks for w, ks in client.processing().items() if ks})
            return bool(busy)

        _wait_for(running, "a cell to start on a worker")
        victim = workers[next(iter(busy))]
        os.kill(victim, signal.SIGKILL)
        runner.join(DEADLINE_S)
        assert not runner.is_alive()
        (outcome,) = result
        assert (outcome.finished, len(outcome.failures)) == (2, 2)
        assert all(cell_path(out, c).exists() for c in redo)
        redone = [r for r in outcome.rows if r["d_max_m"] == 100.0]
        assert len(redone) == 2 and victim not in {r["worker_pid"] for r in redone}

    tables = write_table(outcome.rows, out)
    with tables[0].open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {float(r["d_max_m"]) for r in rows} == {100.0, 150.0}
    figures = write_figures(outcome.rows, spec.swept, out)
    names = {p.name for p in figures}
    assert {"covered_once_fraction_vs_d_max_m.png", "rmse_m_vs_eta.png", "beacons_vs_d_max_m.png"} <= names
    assert all(p.stat().st_size > 1000 for p in figures)


def test_sweep_spec_errors_name_the_field_and_the_command_exits_2(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    base = {"version": 2, "scenarios": ["quick"], "runs": 10}
    cases = [
        ({**base, "grid": {"eta": [0.8, 1.5]}}, "field 'grid.eta[1]' is 1.5, must be in (0, 1]"),
        ({**base, "grid": {"d_max": [100.0]}}, "unknown field(s) 'grid.d_max'"),
        ({**base, "runs": 0}, "field 'runs' is 0"),
        ({**base, "methods": ["best"]}, "field 'methods[0]' is 'best'"),
        ({**base, "seeds": [1, 1]}, "field 'seeds' repeats a value"),
        ({**base, "grid": {"eta": []}}, "field 'grid.eta' must be a non-empty list"),
        ({key: v for key, v in base.items() if key != "scenarios"}, "field 'scenarios' is missing"),
        ({**base, "version": 1}, "coverage_target (eq. 10's 1 - delta) is now required_coverage"),
        ({**base, "grid": {"required_coverage": [1.2]}}, "field 'grid.required_coverage[0]' is 1.2"),
    ]
    for data, message in cases:
        with pytest.raises(SweepSpecError) as info:
            parse_sweep_spec(data, "s.toml")
        assert message in str(info.value), (message, str(info.value))
    # the planner's coverage target is a scenario field, checked as the scenario reader checks it
    spec = parse_sweep_spec({**base, "grid": {"coverage_target": [0.0, 0.95], "required_coverage": [0.9]}}, "s.toml")
    cells = spec.cells()
    assert [(c.coverage_target, c.required_coverage) for c in cells] == [(0.0, 0.9), (0.95, 0.9)]
    assert spec.swept == ["coverage_target"]
    (tmp_path / "bad.toml").write_text('version = 2\nscenarios = ["quick"]\nruns = 10\n[grid]\neta = [2.0]\n')
    assert main(["sweep", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "grid.eta[0]" in err[0]
