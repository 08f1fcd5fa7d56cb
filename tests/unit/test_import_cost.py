"""What the command line loads: the planner's path leaves out the online filter's libraries."""

from __future__ import annotations

import subprocess
import sys

# filterpy and scipy.stats take 0.75 s to import, networkx 0.15 s: a paper plan from the command line
# took 3.8 s with them, of which the plan itself 0.25 s.
HEAVY = ("filterpy", "scipy.stats", "networkx")


def _loaded_after(code: str, names: tuple[str, ...] = HEAVY) -> list[str]:
    out = subprocess.run([sys.executable, "-c", f"{code}\nimport sys\nprint(' '.join(m for m in {names!r} "
                          "if m in sys.modules))"], capture_output=True, text=True, check=True, timeout=120)
    return out.stdout.split()


def test_the_parser_loads_no_numerical_library() -> None:
    """Every ``auvgw`` process builds the parser, a device driver's on the vehicle's computer too: the
    flags' bounds come from the bounds modules, not from the planner and the Monte Carlo engine (with
    them a driver started in 1.4 s and 100 MB, without them in 0.7 s and 50 MB)."""
    assert _loaded_after("import gateway.cli\ngateway.cli.build_parser()",
                         ("numpy", "numba", "scipy", "shapely", "matplotlib", "gateway.planning.plan",
                          "gateway.evaluation.monte_carlo")) == []


def test_planning_from_the_command_line_loads_no_filter_library() -> None:
    """The parser, the planner and a whole plan (its exports too) import none of them; the online
    filter, which runs them, still does."""
    assert _loaded_after("import gateway.cli\ngateway.cli.build_parser()") == []
    assert _loaded_after("from gateway.planning.planner import make_plan\n"
                         "from gateway.planning.scenario import load_scenario\n"
                         "import gateway.planning.export\n"
                         "make_plan(load_scenario('quick'), seed=0)") == []
    assert _loaded_after("import numpy as np\nfrom gateway.nav.filter import FilterParams, NavFilter\n"
                         "NavFilter(np.zeros(5), np.eye(5), FilterParams())") == ["filterpy", "scipy.stats"]
