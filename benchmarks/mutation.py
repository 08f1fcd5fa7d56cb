"""Mutation score of the pure core: how many small planted bugs its fast unit tests catch.

Not part of CI (a full run takes hours). Each mutant is one small change to one
module (a comparison loosened or flipped, an arithmetic operator swapped, a sign
dropped, ``and``/``or`` swapped, a number nudged, a boolean flipped, ``+=`` made
``-=``), written into a scratch copy of the tree; that module's fast unit tests
(``TESTS`` below, no processes) run against it with ``pytest -x`` and a timeout.
A mutant is killed when they fail (or time out: an endless loop is caught
too), survives when they pass. Prints one line per module, the survivors with
their place, and as its last line one JSON object of the figures.

Why a mutator of our own and not mutmut, cosmic-ray or pytest-gremlins: none
is installed here, and each brings what this job does not need: mutmut 3
rewrites every function of the package into a trampoline and runs the whole
suite through its own runner (our integration tests start processes and need
a network namespace), cosmic-ray needs a session database and a config per
module, pytest-gremlins mutates whatever the collected tests import. Here the
unit of work is "this module against these test files", which is forty lines
of ``ast`` and a subprocess; the operators are the classic ones (Offutt's
sufficient set: relational, arithmetic, logical connector, unary, constant).
Mutations inside log calls, messages (f-strings), docstrings, annotations and
numba's ``cache=`` switches are not generated: they change no behaviour a unit
test should pin.

Equivalent mutants (no test could kill them: the program behaves the same)
are excluded by hand in ``EQUIVALENT``, each with its reason; the share is
killed / (generated - equivalent).

    python benchmarks/mutation.py                               # every module, every mutant (hours)
    python benchmarks/mutation.py --module protocols/mission.py --sample 60 --seed 1
    python benchmarks/mutation.py --sample 40 --list-survivors  # 40 mutants per module
    python benchmarks/mutation.py --module gateway/nav/filter.py --index 17 --index 42  # recheck two
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import random
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Module -> its fast unit tests (no processes, no sockets).
_NAV_FUSION = ["tests/unit/test_filter_fusion.py", "tests/unit/test_fusion_recovery.py",
               "tests/unit/test_fusion_terms.py", "tests/unit/test_filter_terms.py"]
TESTS: dict[str, list[str]] = {
    "protocols/mission.py": ["tests/unit/test_mission_protocol.py"],
    "protocols/can_frames.py": ["tests/unit/test_can_frames.py"],
    "gateway/nav/filter.py": _NAV_FUSION,
    "gateway/nav/fusion.py": _NAV_FUSION,
    "gateway/nav/models.py": ["tests/unit/test_geodesy_models.py", "tests/unit/test_usbl_geometry.py",
                              "tests/unit/test_fusion_models.py", *_NAV_FUSION],
    "gateway/nav/batched.py": ["tests/unit/test_batched_filter.py"],
    "gateway/nav/batched_kernels.py": ["tests/unit/test_batched_filter.py"],
    "gateway/nav/error_segments.py": ["tests/unit/test_error_segments.py"],
    "gateway/nav/pass_prediction.py": ["tests/unit/test_pass_prediction.py", "tests/unit/test_coverage_model.py"],
    "gateway/nav/usbl_kernel.py": ["tests/unit/test_fusion_models.py", "tests/unit/test_batched_filter.py"],
    # ErrorPropagator is the reference the compiled recursion is held to, eq. 4 has its own tests
    "gateway/nav/prediction.py": ["tests/unit/test_prediction.py", "tests/unit/test_error_segments.py",
                                  "tests/unit/test_prediction_eq4.py"],
    "gateway/nav/plausibility.py": ["tests/unit/test_plausibility.py"],
    "gateway/nav/sensor_time.py": ["tests/unit/test_sensor_time.py"],
    "gateway/planning/lanes.py": ["tests/unit/test_lanes.py", "tests/unit/test_lane_spacing.py",
                                  "tests/unit/test_planner.py", "tests/unit/test_route_length.py"],
    "gateway/planning/sweep_order.py": ["tests/unit/test_route_length.py"],
    "gateway/evaluation/coverage.py": ["tests/unit/test_evaluation_metrics.py"],
    "gateway/evaluation/metrics.py": ["tests/unit/test_evaluation_metrics.py"],
}

# (module, line, column, mutation) -> why no test can tell the mutant from the original.
EQUIVALENT: dict[tuple[str, int, int, str], str] = {
    ("gateway/evaluation/metrics.py", 21, 12, "Constant: 1e-12 -> 2e-12"):
        "_ROUNDING only absorbs round-off of a fraction equal to 1 - delta; 1e-12 or 2e-12, both are far "
        "above that round-off (1e-16) and far below any real difference between two fractions",
    ("gateway/evaluation/metrics.py", 189, 71, "Constant: 1 -> 2"):
        "reshape(-1) -> reshape(-2): numpy >= 2 takes any negative size as the one unknown dimension",
    ("gateway/evaluation/metrics.py", 193, 56, "Constant: 1 -> 2"):
        "reshape(-1) -> reshape(-2): numpy >= 2 takes any negative size as the one unknown dimension",
    **{("gateway/nav/filter.py", line, column, "Constant: False -> True"):
       f"the open-lower-bound flag of an int field ({name}): Reader.dataclass reads int fields with "
       "Reader.integer, whose bounds are always closed, and ignores the flag"
       for line, column, name in ((103, 41, "heading_reset_after"), (104, 90, "converged_after"),
                                  (107, 43, "position_reset_after"), (108, 33, "nis_window"))},
    ("gateway/nav/sensor_time.py", 682, 19, "Constant: True -> False"):
        "_consistent with an empty run: False sends _reject to its 'start a new run' branch, which sets the "
        "run to [_Candidate(raw, raw or count, arrival)], the very candidate the 'consistent' branch would "
        "append to the empty run (and one frame never reaches resync_frames >= 2)",
    ("gateway/nav/fusion.py", 220, 18, "Constant: True -> False"):
        "_ImpliedFix is private and never assigned to after construction (nor hashed: it holds arrays), "
        "so frozen=False changes nothing",
    ("gateway/nav/fusion.py", 252, 75, "Constant: True -> False"):
        "zip(weights, run, strict=...): weights is built from run, one per entry, so they never differ in length",
    ("gateway/nav/fusion.py", 253, 103, "Constant: True -> False"):
        "zip(weights, run, strict=...): weights is built from run, one per entry, so they never differ in length",
    ("gateway/nav/fusion.py", 388, 58, "Constant: 0 -> 1"):
        "the fix count of a beacon never heard (_passes.get's default (0, -inf)): its last time -inf makes "
        "rx_time - last > PASS_GAP_S true for every rx_time (a NaN one is stale and dropped, and max(-inf, "
        "nan) keeps -inf), so the count is set to 1 and the default's 0 is never read",
    ("gateway/nav/fusion.py", 253, 24, "BinOp: - -> +"):
        "_weighted_mean's spread with (o + m)^T W (o - m) for (o - m)^T W (o - m): the two sums differ by "
        "2 m^T sum_e W_e (o_e - m), which is zero because m = (sum W_e)^-1 sum W_e o_e is the weighted mean "
        "(the same spread to round-off)",
    ("gateway/nav/fusion.py", 622, 16, "BinOp: - -> +"):
        "dead branch: k is None only if no step of the compass run is in the history, but the run's last "
        "step is the one just closed, appended to the history before _after_compass runs",
    ("gateway/nav/error_segments.py", 115, 19, "Constant: 64 -> 65"):
        "CHECKPOINT_STEPS one more: a run keeps its covariance every 65 steps instead of 64, and state(i) "
        "runs again from the checkpoint before i; the same recursion from the same state, so the same "
        "numbers (it costs memory and time, which no unit test measures)",
    ("gateway/nav/error_segments.py", 254, 23, "BinOp: + -> -"):
        "_mirror from b = a - 1 instead of a + 1: p[a - 1, a] = p[a, a - 1], which the step before had just "
        "set from p[a - 1, a], and p[a, a] = p[a, a]; the same matrix",
    ("gateway/nav/error_segments.py", 268, 27, "Constant: 1 -> 2"):
        "compass_update's upper triangle one row deeper: the entry below the diagonal it also updates is "
        "overwritten by _mirror from the one above (and at b = 4 it writes one element past the matrix, "
        "which numba does not check and nothing reads)",
    ("gateway/nav/error_segments.py", 291, 18, "Constant: 2 -> 3"):
        "_fix_reset's 2x2 scratch for the fix's noise made 3x2: polar_noise writes and _fix_reset reads "
        "only its upper-left 2x2, the same numbers",
    ("gateway/nav/error_segments.py", 291, 21, "Constant: 2 -> 3"):
        "_fix_reset's 2x2 scratch for the fix's noise made 2x3: polar_noise writes and _fix_reset reads "
        "only its upper-left 2x2, the same numbers",
    ("gateway/nav/error_segments.py", 302, 18, "Constant: 3 -> 4"):
        "_fix_reset's scratch L^-1 H P given a fourth row that nothing writes or reads",
    **{("gateway/nav/error_segments.py", 293, column, "Constant: 1 -> 2"):
       "the azimuth's variance in metres (r[1, 1] horiz^2) is never the larger at azimuth 0: it is the "
       "angle floor's scale * floor^2 alone, which the range's variance holds too, plus eq. 9's relative "
       "errors; so max() takes r[0, 0] whatever the second term reads (prediction.fix_covariance's max, "
       "kept alike)" for column in (25, 28)},
    ("gateway/nav/pass_prediction.py", 468, 55, "BinOp: * -> /"):
        "_fuse's azimuth row times its heading term, which _fix_model always sets to -1: times -1 and "
        "over -1 are the same number to the bit",
    ("gateway/nav/pass_prediction.py", 169, 18, "Constant: True -> False"):
        "_Fixes is private and never assigned to after construction (nor hashed: it holds arrays), "
        "so frozen=False changes nothing",
    ("gateway/nav/pass_prediction.py", 66, 11, "Constant: 1 -> 2"):
        "MAX_BINS doubled: beacons spread far apart with a short reach get narrower bins, never narrower than "
        "the reach, so every pose still finds every beacon in reach in its own or a neighbouring bin; it costs "
        "memory",
    ("gateway/nav/pass_prediction.py", 100, 29, "Constant: 1 -> 2"):
        "_gather's neighbourhood two bins back along x instead of one: a superset of the candidates, each "
        "still tested against the reach, so the same beacon heard and first pose reached; it costs time",
    ("gateway/nav/pass_prediction.py", 100, 45, "Constant: 2 -> 3"):
        "_gather's neighbourhood two bins on along x instead of one: a superset of the candidates (as above)",
    ("gateway/nav/pass_prediction.py", 101, 33, "Constant: 1 -> 2"):
        "_gather's neighbourhood two bins back along y instead of one: a superset of the candidates (as above)",
    ("gateway/nav/pass_prediction.py", 101, 49, "Constant: 2 -> 3"):
        "_gather's neighbourhood two bins on along y instead of one: a superset of the candidates (as above)",
    ("gateway/nav/pass_prediction.py", 113, 18, "BinOp: - -> +"):
        "_nearest_heard's horizontal reach squared as reach2 + dz2: bins wider than the reach (a superset of "
        "the candidates), and no early return when the reach is below the depth, where no pose is within "
        "reach2 of a beacon at dz2 below anyway: the same beacons heard; it costs time",
    ("gateway/nav/pass_prediction.py", 118, 27, "Constant: 0 -> 1"):
        "_nearest_heard's n_near, at_x and at_y starting at 1: the first pose (i == 0) gathers its "
        "neighbourhood and sets all three before any is read",
    ("gateway/nav/pass_prediction.py", 151, 27, "Constant: 0 -> 1"):
        "_first_in_reach's n_near, at_x and at_y starting at 1: the first pose (i == 0) gathers its "
        "neighbourhood and sets all three before any is read",
    ("gateway/nav/pass_prediction.py", 130, 88, "Compare: < -> <="):
        "_nearest_heard's tie rule b <= heard[i] for b < heard[i]: each candidate is a different beacon, "
        "so b never equals the one already heard at the pose (and with none heard, best is inf and no d2 "
        "ties it)",
    ("gateway/nav/pass_prediction.py", 335, 11, "Constant: 1 -> 2"):
        "_recursion's product tree at least two leaves wide instead of one: a larger tree, its leaves past "
        "the last event the identity, and a pair's product assembled from the same leaves in the same order",
    ("gateway/nav/pass_prediction.py", 336, 10, "Compare: < -> <="):
        "_recursion's product tree doubled once more when the events are a power of two: a larger tree "
        "(as above)",
    ("gateway/nav/pass_prediction.py", 336, 29, "Constant: 1 -> 2"):
        "_recursion's product tree at least two leaves wide when there are fewer events (as above)",
    ("gateway/nav/pass_prediction.py", 337, 16, "Constant: 2 -> 3"):
        "_recursion's product tree a power of three leaves wide: the bottom-up range query over leaves "
        "[size, size + events) is correct for any size (a node is its right child times its left, the "
        "right-hand nodes of a range applied latest first), so the same products",
    ("gateway/nav/pass_prediction.py", 340, 21, "Constant: 2 -> 3"):
        "_recursion's product tree allocated half as large again: the nodes past 2 size are never "
        "written or read",
    ("gateway/nav/pass_prediction.py", 138, 110, "Constant: 1 -> 2"):
        "first_in_reach's reshape(-2, 2) for reshape(-1, 2): numpy takes any negative size as the one "
        "to infer, so the same (B, 2) array",
    ("gateway/nav/pass_prediction.py", 241, 15, "Compare: >= -> >"):
        "PassPredictor's cache evicting at 17 sets instead of 16: one more set kept, the same covariances "
        "returned for every set; it costs memory",
    ("gateway/nav/pass_prediction.py", 78, 13, "BinOp: / -> *"):
        "_bins' count along x as the span times the bin width for the span over it: more bins than "
        "beacons' rows (empty ones), each pose still checks its own and the neighbouring bins, so the same "
        "beacon is heard and first reached; it costs memory (the count is no longer bounded by MAX_BINS)",
    ("gateway/nav/batched_kernels.py", 90, 18, "Constant: 11 -> 12"):
        "the predict kernel's scratch buffer cs one entry longer: its loops run over the 11 sigma points "
        "and never read the twelfth",
    ("gateway/nav/batched_kernels.py", 316, 23, "Constant: 4 -> 5"):
        "_update's view dzs of the work array one column wider (2:5): only its columns 0 and 1 are written "
        "and read, and the third column overlaps no other view that is",
    ("gateway/nav/batched_kernels.py", 482, 64, "Constant: 0.0 -> 1.0"):
        "first_arrivals' east offset of a run that hears nothing starting at 1 instead of 0: the Monte "
        "Carlo reads dx only for the runs that hear a beacon (per_run > 0), where it is always set",
    ("gateway/nav/batched_kernels.py", 93, 34, "Constant: 1 -> 2"):
        "the predict kernel's scratch buffer of the moving sigma points' headings one entry longer: "
        "its loops run to 2 * _MOVING + 1 and never read the extra entry",
    ("gateway/nav/batched.py", 257, 20, "Constant: 1 -> 2"):
        "w = self.wc[1] -> self.wc[2]: the covariance weights of the 2n non-central sigma points are all "
        "np.full's 0.5 / (n + lambda) (only wc[0] is set apart), so wc[2] is wc[1] to the bit",
    ("gateway/evaluation/metrics.py", 194, 58, "Constant: 0 -> 1"):
        "calibration_success with no runs: np.zeros(1) instead of np.zeros(0) as the fixes gives a near matrix "
        "of one row, but np.add.at adds it at no index (run_of_fix is empty): the (0, m) result is the same",
    ("gateway/nav/fusion.py", 525, 11, "Compare: <= -> <"):
        "_predict at time == filter.time: a fix's time is strictly after its record's start, so this only "
        "happens after an earlier _predict of the same record to the same time, which already capped the "
        "heading (same var_w) and whose frac - done is now 0 (inflate by 0); the updates in between only "
        "lower the heading variance, and NavFilter.predict ignores dt = 0",
    # A float boundary between two computed irrational quantities: only an input built to hit the
    # equality exactly could tell > from >= (equivalent in practice, not in principle).
    ("gateway/nav/fusion.py", 681, 31, "Compare: > -> >="):
        "equivalent in practice: the run's chi-square spread equal to its quantile chi2.ppf(p, 2 (n - 1)) to "
        "the last bit",
    ("protocols/mission.py", 432, 22, "Constant: 0 -> 1"):
        "MissionSender.__init__'s _count is never read before download() sets it to 0 again (and "
        "MISSION_COUNT to the vehicle's count): only the download handlers read it",
    ("gateway/planning/lanes.py", 152, 37, "Constant: 1.0 -> 2.0"):
        "_line_pieces' strip boxes starting 2 m instead of 1 m before x_span[0], the rotated area's own min x: "
        "the area has no point there either way, so area & box is the same set and every part the same",
    ("gateway/planning/lanes.py", 152, 78, "Constant: 1.0 -> 2.0"):
        "_line_pieces' strip boxes ending 2 m instead of 1 m past x_span[1], the rotated area's own max x: "
        "the area has no point there either way, so area & box is the same set and every part the same",
    ("gateway/planning/lanes.py", 132, 44, "Compare: > -> >="):
        "_intervals letting a piece exactly min_length (1 m) long through: its only caller drops every "
        "interval not longer than 1 m the next line, and a straight piece along x is never shorter than "
        "its x extent (sqrt(dx^2 + dy^2) >= |dx| in floats too), so that piece is dropped there",
    ("gateway/planning/lanes.py", 132, 11, "BoolOp: and -> or"):
        "_intervals letting every LineString through whatever its length (a non-LineString part is a "
        "point, of length 0): its only caller drops every interval not longer than 1 m the next line, and "
        "a piece's x extent is never more than its length, so the pieces it adds are all dropped there",
    ("gateway/planning/lanes.py", 231, 41, "Compare: == -> !="):
        "cells_at's zigzag starting with the lane the other way round: the cell is then the original's "
        "'every lane reversed' variant, whose four Cell.variants are the original's four in another order, "
        "and order_cells tries them all; the swept water is the same. Only which of two equally short tours "
        "is met first can differ (and GEOS round-off: on 1 of 60 random areas unary_union of the flat "
        "buffers lost 17 % of the water for one orientation and not the other, a GEOS fault, not this code)",
    # Float ties and round-off thresholds: only an input built to hit them to the bit could tell.
    ("gateway/planning/lanes.py", 300, 39, "Constant: 2 -> 3"):
        "equivalent in practice: key < best[:3] differs from key < best[:2] only when two candidate "
        "directions give the same lane count and the same total length to the last bit (the later one then "
        "wins); the directions are different rotations of the area, and the rule (fewest, then shortest) "
        "holds either way",
    ("gateway/planning/lanes.py", 252, 61, "Constant: 1e-06 -> 2e-06"):
        "equivalent in practice: the bound drops repeated vertices (zero-length legs) of a contour chain; "
        "1 or 2 micrometres, both are far above coordinate round-off (1e-12 m) and far below anything a "
        "mission can hold (a waypoint's 1e-7 degree is a centimetre)",
    ("gateway/evaluation/coverage.py", 67, 9, "Constant: 1 -> 2"):
        "_EMPTY only needs to lie beyond every grid index (an empty range [_EMPTY, _EMPTY - 1]); 1 << 40 "
        "and 2 << 40 both do",
    ("gateway/planning/sweep_order.py", 52, 8, "BinOp: // -> /"):
        "joins_lower_bound's piece count as a float: len(dist) is even, so n is the same whole number, "
        "n == 1 reads it alike and arange(2 n) // 2 gives each end the same owner",
    ("gateway/planning/sweep_order.py", 30, 13, "Constant: 2000 -> 2001"):
        "MAX_PASSES only stops a search that has not converged; on any tour a test (or a plan) orders, "
        "improve finds no shorter move within tens of passes",
    ("gateway/planning/sweep_order.py", 31, 13, "Constant: 1e-06 -> 2e-06"):
        "MIN_GAIN_M: a move that shortens the route by one to two micrometres, which no distance in a "
        "plan resolves",
    ("gateway/planning/sweep_order.py", 102, 7, "Compare: <= -> <"):
        "the best gain exactly MIN_GAIN_M (a float equal to 1e-6 m): never met by sums of distances",
    ("gateway/planning/sweep_order.py", 137, 15, "Compare: > -> >="):
        "the best gain exactly MIN_GAIN_M (a float equal to 1e-6 m): never met by sums of distances",
    ("gateway/planning/sweep_order.py", 104, 7, "Compare: >= -> >"):
        "a reversal and a mirror of exactly equal gain: either is the best move, as specified",
    ("gateway/planning/sweep_order.py", 137, 64, "Compare: > -> >="):
        "two block moves of exactly equal gain: either is the best move, as specified",
    ("gateway/planning/sweep_order.py", 146, 17, "Compare: < -> <="):
        "slot == s lies inside the block, masked to -inf, so it is never the chosen slot",
    ("gateway/planning/sweep_order.py", 117, 11, "Compare: >= -> >"):
        "a block as long as the whole tour: every slot lies inside it or next to it, so every gain is "
        "-inf and no move is made, as when the loop stops before it",
    ("gateway/planning/lanes.py", 325, 69, "Compare: > -> >="):
        "a dark patch of exactly MIN_DARK_M2 (1 m2) to the last bit: areas of shapely differences are never "
        "that round, and the bound only drops rounding slivers",
    ("gateway/planning/lanes.py", 252, 43, "Compare: > -> >="):
        "a contour chain's leg exactly 1e-6 m long to the last bit: the bound drops repeated vertices "
        "(zero-length legs), and no real leg is within orders of magnitude of it",
    ("gateway/evaluation/coverage.py", 67, 14, "Constant: 40 -> 41"):
        "_EMPTY only needs to lie beyond every grid index; 1 << 40 and 1 << 41 both do",
    ("gateway/evaluation/coverage.py", 145, 32, "Constant: 1 -> 2"):
        "the row fill's difference array one column wider: its ends are clipped to n_y, so the extra "
        "column is never written, and the cumulative sum is cut to n_y columns",
    ("gateway/evaluation/coverage.py", 250, 82, "Constant: 1 -> 2"):
        "an empty scanline range [_EMPTY, _EMPTY - 2] is as empty as [_EMPTY, _EMPTY - 1]: every use "
        "takes lengths max(hi - lo + 1, 0), and the comparisons that find changed lines see the same "
        "value on both sides",
    ("gateway/evaluation/coverage.py", 144, 52, "Constant: 0 -> 1"):
        "a run's end clipped to column 1 instead of 0 (a run ending west of the grid) fills column 0, "
        "which lies beside that crossing and is put to the exact test, which decides it",
    ("gateway/evaluation/coverage.py", 217, 57, "UnaryOp: drop unary -"):
        "the poses before the vehicle first moves take chord 1's heading (zero, so north) instead of the "
        "first moving one's: they stand on one spot, and a ping line turning on the spot sweeps no cell "
        "(tested: waiting at the start paints what the lane alone does)",
    ("gateway/evaluation/coverage.py", 268, 24, "Compare: > -> >="):
        "a ping line whose across-track component is exactly 1e-9 along the scanlines: the bound only keeps "
        "lines parallel to the scanlines (0) from dividing by zero",
    ("gateway/evaluation/coverage.py", 240, 25, "Compare: >= -> >"):
        "only a step whose mean ping line is at exactly 45 deg to the grid differs (which axis it is scanned "
        "along); the footprint model allows either (module docstring: a centre on such a line may fall to "
        "either side), so a test may not prefer one",
    ("gateway/evaluation/coverage.py", 241, 79, "Compare: >= -> >"):
        "the sign along axis 1 is only used where |smy| > |smx| >= 0 (step_axis, the line above), so smy is "
        "never 0 there and smy >= 0 is smy > 0",
}

_COMPARE = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
            ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_BINOP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Div,
          ast.Mod: ast.FloorDiv, ast.Pow: ast.Mult}
_SYMBOL = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!=",
           ast.Is: "is", ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in", ast.Add: "+", ast.Sub: "-",
           ast.Mult: "*", ast.Div: "/", ast.FloorDiv: "//", ast.Mod: "%", ast.Pow: "**", ast.And: "and",
           ast.Or: "or"}
_LOG_NAMES = {"log", "logger", "logging"}


@dataclass(frozen=True)
class Mutant:
    module: str
    index: int  # the index-th mutable node in walk order
    line: int
    column: int  # two mutants of one kind on one line (a table row) differ here
    description: str


def _skipped_nodes(tree: ast.AST) -> set[int]:
    """ids of nodes inside annotations, docstrings, f-strings, log calls and compile-cache switches."""
    skip: set[int] = set()

    def mark(node: ast.AST | None) -> None:
        if node is not None:
            skip.update(id(n) for n in ast.walk(node))

    for node in ast.walk(tree):
        if isinstance(node, ast.arg | ast.AnnAssign):
            mark(node.annotation)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            mark(node.returns)
            for decorator in node.decorator_list:  # @numba.njit(cache=...): where the machine code is kept
                if isinstance(decorator, ast.Call):
                    for keyword in decorator.keywords:
                        if keyword.arg == "cache":
                            mark(keyword)
        if isinstance(node, ast.JoinedStr):
            mark(node)
        if isinstance(node, ast.keyword) and node.arg == "slots":
            mark(node)  # @dataclass(slots=...): memory layout, not behaviour (frozen still holds)
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            mark(node)  # docstrings
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                and isinstance(node.func.value, ast.Name) and node.func.value.id in _LOG_NAMES:
            mark(node)
    return skip


def _mutations(node: ast.AST) -> Iterator[tuple[str, ast.AST]]:
    """(description, replacement node) for every mutation of ``node`` itself."""
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _COMPARE:
        op = type(node.ops[0])
        new = copy.copy(node)
        new.ops = [_COMPARE[op]()]
        yield f"{_SYMBOL[op]} -> {_SYMBOL[_COMPARE[op]]}", new
    elif isinstance(node, ast.BinOp) and type(node.op) in _BINOP:
        op = type(node.op)
        new_bin = copy.copy(node)
        new_bin.op = _BINOP[op]()
        yield f"{_SYMBOL[op]} -> {_SYMBOL[_BINOP[op]]}", new_bin
    elif isinstance(node, ast.AugAssign) and type(node.op) in (ast.Add, ast.Sub):
        new_aug = copy.copy(node)
        new_aug.op = ast.Sub() if isinstance(node.op, ast.Add) else ast.Add()
        yield f"{_SYMBOL[type(node.op)]}= -> {_SYMBOL[type(new_aug.op)]}=", new_aug
    elif isinstance(node, ast.BoolOp):
        new_bool = copy.copy(node)
        new_bool.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        yield f"{_SYMBOL[type(node.op)]} -> {_SYMBOL[type(new_bool.op)]}", new_bool
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.Not):
        yield f"drop unary {'-' if isinstance(node.op, ast.USub) else 'not'}", node.operand
    elif isinstance(node, ast.Constant) and type(node.value) in (int, float, bool):
        v = node.value
        if isinstance(v, bool):
            yield f"{v} -> {not v}", ast.Constant(not v)
        elif isinstance(v, int):
            yield f"{v} -> {v + 1}", ast.Constant(v + 1)
        else:
            new_v = 2.0 * v if v != 0.0 else 1.0
            yield f"{v!r} -> {new_v!r}", ast.Constant(new_v)


def _sites(source: str) -> list[tuple[ast.AST, str, ast.AST]]:
    """Every (node, description, replacement) of a module, in a fixed order."""
    tree = ast.parse(source)
    skip = _skipped_nodes(tree)
    return [(node, d, new) for node in ast.walk(tree) if id(node) not in skip for d, new in _mutations(node)]


def enumerate_mutants(module: str) -> list[Mutant]:
    source = (ROOT / module).read_text()
    return [Mutant(module, i, getattr(node, "lineno", 0), getattr(node, "col_offset", 0), f"{type(node).__name__}: {d}")
            for i, (node, d, _) in enumerate(_sites(source))]


def mutated_source(module: str, index: int) -> str:
    tree = ast.parse((ROOT / module).read_text())
    skip = _skipped_nodes(tree)
    sites = [(node, new) for node in ast.walk(tree) if id(node) not in skip for _, new in _mutations(node)]
    target, replacement = sites[index]
    for parent in ast.walk(tree):
        for name, value in ast.iter_fields(parent):
            if value is target:
                setattr(parent, name, replacement)
                return ast.unparse(ast.fix_missing_locations(tree))
            if isinstance(value, list):
                for k, item in enumerate(value):
                    if item is target:
                        value[k] = replacement
                        return ast.unparse(ast.fix_missing_locations(tree))
    raise RuntimeError(f"mutation site {index} of {module} not found")


def _pytest(scratch: Path, tests: list[str], timeout: float) -> tuple[bool, float, str]:
    """(tests passed, seconds, the end of pytest's output); a timeout counts as failed."""
    started = time.monotonic()
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "--hypothesis-seed=0",
           "-o", "addopts=", *tests]
    try:
        result = subprocess.run(cmd, cwd=scratch, capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, time.monotonic() - started, f"timed out after {timeout:.0f} s"
    tail = (result.stdout + result.stderr).decode(errors="replace")[-2000:]
    return result.returncode == 0, time.monotonic() - started, tail


def _scratch_tree() -> Path:
    scratch = Path(tempfile.mkdtemp(prefix="auvgw-mutation-"))
    for name in ("protocols", "links", "gateway", "sim_vehicle", "sim_usv", "tests", "pyproject.toml"):
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, scratch / name, ignore=shutil.ignore_patterns("__pycache__", "*_out"))
        elif src.exists():
            shutil.copy2(src, scratch / name)
    return scratch


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--module", action="append", choices=sorted(TESTS), help="only these (repeatable)")
    parser.add_argument("--sample", type=int, default=0, help="at most this many mutants per module, at random")
    parser.add_argument("--seed", type=int, default=0, help="the sample's random seed")
    parser.add_argument("--list-survivors", action="store_true", help="print every surviving mutant")
    parser.add_argument("--index", type=int, action="append",
                        help="only the mutant of this index (repeatable, with one --module): to recheck survivors")
    args = parser.parse_args(argv)
    if args.index and len(args.module or []) != 1:
        parser.error("--index needs exactly one --module")
    modules = args.module or sorted(TESTS)
    scratch = _scratch_tree()
    figures: dict[str, float | int | str] = {}
    try:
        print(f"{'module':36s} {'mutants':>7s} {'equiv':>5s} {'killed':>6s} {'survived':>8s} {'share':>6s}"
              f" {'s/mutant':>8s}")
        for module in modules:
            tests = TESTS[module]
            ok, baseline, output = _pytest(scratch, tests, timeout=1200.0)
            if not ok:
                raise SystemExit(f"{module}: its tests fail unmutated ({' '.join(tests)}): fix that first\n{output}")
            mutants = enumerate_mutants(module)
            places = {(m.module, m.line, m.column, m.description) for m in mutants}
            for key in EQUIVALENT:
                if key[0] == module and key not in places:  # the module changed under it: recheck by hand
                    print(f"    stale EQUIVALENT entry, no such mutant: {key}", flush=True)
            if args.index:
                mutants = [m for m in mutants if m.index in set(args.index)]
            elif args.sample and len(mutants) > args.sample:
                mutants = sorted(random.Random(f"{args.seed}:{module}").sample(mutants, args.sample),
                                 key=lambda m: m.index)
            original = (scratch / module).read_text()
            killed, survivors, equivalent, spent = 0, [], 0, 0.0
            for m in mutants:
                if (m.module, m.line, m.column, m.description) in EQUIVALENT:
                    equivalent += 1
                    continue
                (scratch / module).write_text(mutated_source(module, m.index))
                try:
                    passed, seconds, _ = _pytest(scratch, tests, timeout=3.0 * baseline + 10.0)
                finally:
                    (scratch / module).write_text(original)
                spent += seconds
                if passed:
                    survivors.append(m)
                else:
                    killed += 1
            scored = len(mutants) - equivalent
            share = killed / scored if scored else 1.0
            per = spent / max(scored, 1)
            print(f"{module:36s} {len(mutants):7d} {equivalent:5d} {killed:6d} {len(survivors):8d} "
                  f"{share:6.1%} {per:8.1f}", flush=True)
            if args.list_survivors:
                for m in survivors:
                    print(f"    survived {m.module}:{m.line}:{m.column} #{m.index} {m.description}", flush=True)
            key = module.removesuffix(".py").replace("/", "_").removeprefix("gateway_").removeprefix("protocols_")
            figures[f"killed_share_{key}"] = round(share, 4)
            figures[f"mutants_scored_{key}"] = scored
            figures[f"mutants_survived_{key}"] = len(survivors)
            figures[f"baseline_tests_s_{key}"] = round(baseline, 1)
        figures["sample_per_module"] = f"indices {sorted(args.index)}" if args.index else args.sample or "all"
        figures["seed"] = args.seed
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
