"""``auvgw sweep`` specifications: a TOML grid over scenarios, seeds and planner knobs, expanded to cells.

A cell is one plan (a scenario with some fields replaced) evaluated by the
``auvgw evaluate`` Monte Carlo for each method. The file::

    version = 2
    scenarios = ["paper"]          # shipped names or TOML paths (relative to this file)
    runs = 500                     # Monte Carlo runs per cell and method
    seeds = [0, 1]                 # plan and Monte Carlo seed (default [0])
    methods = ["proposed"]         # default: ukf_only, random_beacons, proposed
    epsilon = 0.05                 # eq. 10 (default 0.05)
    cell_size_m = 10.0             # coverage grid (default 10 m)

    [grid]                         # each a list; the cells are every combination
    d_max_m = [300.0, 500.0]       # usbl.d_max_m
    eta = [0.8, 0.9]               # usbl.eta
    lane_overlap = [0.1, 0.2]      # sonar.lane_overlap
    max_error_m = [150.0]          # planner.max_error_m
    coverage_target = [0.95, 0.98] # planner.coverage_target: the beacons' coverage goal (0: Algorithm 1)
    required_coverage = [0.9]      # eq. 10's 1 - delta: the share of the target a run must see

Version 1 called eq. 10's ``1 - delta`` ``coverage_target``, before the
planner had one of its own; a version 1 file is refused with that said.

It is read once, by the project's settings reader (errors name the field);
the grid's values are checked again by the scenario reader in each cell,
as if they stood in the scenario file (``scenario.Override``).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from gateway.evaluation.monte_carlo import METHODS
from protocols.settings import Reader, SettingsError, read_toml

SPEC_VERSION = 2
MAX_CELLS = 10_000  # a sweep larger than this is a typo in a grid, not a plan

# grid key -> the scenario field it stands for (None: an evaluation option)
GRID_FIELDS: dict[str, str | None] = {
    "d_max_m": "usbl.d_max_m",
    "eta": "usbl.eta",
    "lane_overlap": "sonar.lane_overlap",
    "max_error_m": "planner.max_error_m",
    "coverage_target": "planner.coverage_target",
    "required_coverage": None,
}
# (lowest, highest, lowest excluded) per grid key, as the scenario reader bounds the fields
GRID_LIMITS: dict[str, tuple[float, float, bool]] = {
    "d_max_m": (0.0, 20_000.0, True),
    "eta": (0.0, 1.0, True),
    "lane_overlap": (0.0, 0.9, False),
    "max_error_m": (0.0, 20_000.0, True),
    "coverage_target": (0.0, 1.0, False),
    "required_coverage": (0.0, 1.0, False),
}


class SweepSpecError(SettingsError):
    """A sweep specification with a missing, unknown or invalid field; the message names it."""


@dataclass(frozen=True, slots=True)
class Cell:
    """One plan of the sweep: a scenario, a seed and the grid values it takes (None: the scenario's)."""

    scenario: str
    seed: int
    d_max_m: float | None = None
    eta: float | None = None
    lane_overlap: float | None = None
    max_error_m: float | None = None
    coverage_target: float | None = None
    required_coverage: float | None = None

    @property
    def cell_id(self) -> str:
        """A file name that says what the cell is and stays the same from run to run."""
        values = asdict(self)
        text = json.dumps(values, sort_keys=True)
        short = hashlib.sha256(text.encode()).hexdigest()[:10]
        name = Path(self.scenario).stem
        parts = [f"{k}{v:g}" for k, v in values.items() if isinstance(v, float)]
        return "_".join([name, f"seed{self.seed}", *parts, short])

    def parameters(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class SweepSpec:
    source: str
    scenarios: tuple[str, ...]
    runs: int
    seeds: tuple[int, ...]
    methods: tuple[str, ...]
    epsilon: float
    cell_size_m: float
    grid: dict[str, tuple[float, ...]]

    @property
    def swept(self) -> list[str]:
        """The parameters that take more than one value (the figures' x axes)."""
        names = [k for k, v in self.grid.items() if len(v) > 1]
        if len(self.seeds) > 1:
            names.append("seed")
        return names

    def cells(self) -> list[Cell]:
        keys = list(self.grid)
        out = []
        for scenario, seed in itertools.product(self.scenarios, self.seeds):
            for values in itertools.product(*(self.grid[k] for k in keys)):
                out.append(Cell(scenario, seed, **dict(zip(keys, values, strict=True))))
        return out


def read_sweep_spec(path: Path) -> SweepSpec:
    return parse_sweep_spec(read_toml(path, "sweep spec", SweepSpecError), str(path), path.parent)


def parse_sweep_spec(data: dict[str, Any], source: str, base_dir: Path | None = None) -> SweepSpec:
    root = Reader(data, source, "", SweepSpecError)
    version = root.integer("version")
    if version == 1:
        raise root.fail("version", f"is 1, this sweep reads version {SPEC_VERSION}: version 1's grid "
                        "coverage_target (eq. 10's 1 - delta) is now required_coverage, and coverage_target "
                        "is planner.coverage_target")
    if version != SPEC_VERSION:
        raise root.fail("version", f"is {version}, this sweep reads version {SPEC_VERSION}")
    scenarios = root.texts("scenarios")
    if not scenarios:
        raise root.fail("scenarios", "is empty: name at least one scenario")
    resolved = tuple(_scenario_path(s, base_dir) for s in scenarios)
    runs = root.integer("runs", lo=1, hi=100_000)
    seeds = tuple(_integers(root, "seeds", [0], lo=0, hi=2**32 - 1))
    methods = root.texts("methods", METHODS)
    for i, m in enumerate(methods):
        if m not in METHODS:
            raise root.fail(f"methods[{i}]", f"is {m!r}, must be one of {', '.join(map(repr, METHODS))}")
    if not methods:
        raise root.fail("methods", "is empty: name at least one method")
    epsilon = root.number("epsilon", 0.05, lo=0.0, hi=1.0)
    cell_size = root.number("cell_size_m", 10.0, lo=0.5, hi=1000.0)
    table = root.table("grid", required=False)
    grid: dict[str, tuple[float, ...]] = {}
    for key in GRID_FIELDS:
        if table.has(key):
            lo, hi, lo_open = GRID_LIMITS[key]
            grid[key] = tuple(_numbers(table, key, lo, hi, lo_open))
    table.check_unknown(f"known: {', '.join(GRID_FIELDS)}")
    root.check_unknown()
    spec = SweepSpec(source, resolved, runs, seeds, tuple(methods), epsilon, cell_size, grid)
    count = len(spec.cells())
    if count > MAX_CELLS:
        raise SweepSpecError(f"{source}: the grid makes {count} cells, more than {MAX_CELLS}")
    return spec


def _scenario_path(name: str, base_dir: Path | None) -> str:
    """A shipped name as it is; a TOML path relative to the spec file made absolute (workers
    may run elsewhere)."""
    if not name.endswith(".toml"):
        return name
    path = Path(name)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    return str(path.resolve())


def _raw_list(reader: Reader, key: str, default: list[Any] | None) -> list[Any]:
    reader.used.add(key)
    value = reader.data.get(key, default)
    if value is None:
        raise reader.fail(key, "is missing")
    if not isinstance(value, list) or not value:
        raise reader.fail(key, f"must be a non-empty list, got {value!r}"[:120])
    return value


def _numbers(reader: Reader, key: str, lo: float, hi: float, lo_open: bool) -> list[float]:
    values = _raw_list(reader, key, None)
    out = []
    for i, v in enumerate(values):
        name = f"{key}[{i}]"
        out.append(Reader({name: v}, reader.source, reader.where, reader.error).number(name, lo=lo, hi=hi,
                                                                                       lo_open=lo_open))
    if len(set(out)) != len(out):
        raise reader.fail(key, f"repeats a value: {values}")
    return out


def _integers(reader: Reader, key: str, default: list[int], lo: int, hi: int) -> list[int]:
    values = _raw_list(reader, key, default)
    out = [Reader({f"{key}[{i}]": v}, reader.source, reader.where, reader.error).integer(f"{key}[{i}]", lo=lo, hi=hi)
           for i, v in enumerate(values)]
    if len(set(out)) != len(out):
        raise reader.fail(key, f"repeats a value: {values}")
    return out
