"""Every command-line value checked at the door (issue 15): one line naming the flag or field, exit 2.

One table: each row of issue 15's table of what was seen, then one bad value
for every flag of ``plan``, ``evaluate``, ``demo`` and ``gateway``. Each is run
in-process through ``gateway.cli.main`` (nothing is planned, flown or started
when the check works), within 30 s. A property test then draws flag values
for ``auvgw plan quick``, the numbers that break code (NaN, infinities,
negatives, huge) among them: each draw ends in exit 0 or 2, and a plan
written with exit 0 passes the plan file's own checks.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from gateway import cli
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from links import netns
from protocols.settings import dumps_toml

LIMIT_S = 30.0


class Files:
    """Files the rows refer to, made once."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.plan = root / "plan.json"
        make_plan(load_scenario("quick"), seed=0).write(self.plan)
        data = json.loads(self.plan.read_text())
        data["d_max_m"] = -1.0
        self.negative_d_max_plan = root / "negative_d_max.json"
        self.negative_d_max_plan.write_text(json.dumps(data))
        self.not_json = root / "not_json.json"
        self.not_json.write_text("this is no plan\n")
        self.a_file = root / "a_file"  # --out pointing at a file: no directory can be made there
        self.a_file.write_text("")
        gateway = {"version": 1, "vehicle_id": "auv1", "plan": "plan.json",
                   "can": {"interface": "virtual", "channel": "x"},
                   "zenoh": {"listen": ["tcp/127.0.0.1:0"]}}
        self.gateway = root / "gateway.toml"
        self.gateway.write_text(dumps_toml(gateway))
        self.gateway_not_json = root / "gateway_not_json.toml"
        self.gateway_not_json.write_text(dumps_toml({**gateway, "plan": "not_json.json"}))

    def out(self) -> str:
        return str(self.root / "out")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Files:
    return Files(tmp_path_factory.mktemp("cli"))


Argv = Callable[[Files], list[str]]

# (id, argv, what the message must name: every one of these substrings)
CASES: list[tuple[str, Argv, tuple[str, ...]]] = [
    # issue 15's table, row by row
    ("issue: plan --d-max 0", lambda f: ["plan", "paper", "--d-max", "0", "--out", f.out()],
     ("--d-max", "'usbl.d_max_m'")),
    ("issue: plan --d-max -5", lambda f: ["plan", "paper", "--d-max", "-5", "--out", f.out()],
     ("--d-max", "'usbl.d_max_m'")),
    ("issue: plan --d-max nan", lambda f: ["plan", "paper", "--d-max", "nan", "--out", f.out()],
     ("--d-max", "'usbl.d_max_m'", "finite")),
    # the AUV runs 100 m above the beacons: both numbers in the message
    ("issue: plan --d-max 50", lambda f: ["plan", "paper", "--d-max", "50", "--out", f.out()],
     ("--d-max", "'usbl.d_max_m'", "50 m", "100 m")),
    ("issue: plan --decoys -3", lambda f: ["plan", "paper", "--decoys", "-3", "--out", f.out()], ("--decoys",)),
    ("issue: gateway, plan not JSON", lambda f: ["gateway", "--config", str(f.gateway_not_json)],
     ("plan", "not_json.json")),
    ("issue: evaluate plan with d_max_m -1",
     lambda f: ["evaluate", str(f.negative_d_max_plan), "--runs", "2", "--out", f.out()], ("'d_max_m'",)),
    # plan: every flag
    ("plan scenario", lambda f: ["plan", "nowhere", "--out", f.out()], ("'nowhere'",)),
    ("plan --out", lambda f: ["plan", "quick", "--out", str(f.a_file / "sub")], ("--out",)),
    ("plan --seed", lambda f: ["plan", "quick", "--seed", "-1", "--out", f.out()], ("--seed",)),
    ("plan --no-beacons", lambda f: ["plan", "quick", "--no-beacons=yes", "--out", f.out()], ("--no-beacons",)),
    ("plan --direction-deg", lambda f: ["plan", "quick", "--direction-deg", "nan", "--out", f.out()],
     ("--direction-deg",)),
    ("plan --eta", lambda f: ["plan", "quick", "--eta", "0", "--out", f.out()], ("--eta", "'usbl.eta'")),
    ("plan --overlap", lambda f: ["plan", "quick", "--overlap", "1.5", "--out", f.out()],
     ("--overlap", "'sonar.lane_overlap'")),
    ("plan --margin", lambda f: ["plan", "quick", "--margin=-1", "--out", f.out()],
     ("--margin", "'planner.obstacle_margin_m'")),
    ("plan --max-error", lambda f: ["plan", "quick", "--max-error", "inf", "--out", f.out()],
     ("--max-error", "'planner.max_error_m'")),
    ("plan --prediction", lambda f: ["plan", "quick", "--prediction", "eq5", "--out", f.out()],
     ("--prediction", "'planner.prediction'", "'eq4'")),
    ("plan --coverage-target", lambda f: ["plan", "quick", "--coverage-target", "2", "--out", f.out()],
     ("--coverage-target", "'planner.coverage_target'")),
    ("plan --on-track", lambda f: ["plan", "quick", "--on-track=no", "--out", f.out()], ("--on-track",)),
    ("plan --decoys huge", lambda f: ["plan", "quick", "--decoys", "1000000", "--out", f.out()], ("--decoys",)),
    ("plan --progress", lambda f: ["plan", "quick", "--progress=all", "--out", f.out()], ("--progress",)),
    # evaluate: every flag
    ("evaluate target", lambda f: ["evaluate", "nowhere.toml", "--out", f.out()], ("nowhere.toml",)),
    ("evaluate --out", lambda f: ["evaluate", str(f.plan), "--out", str(f.a_file / "sub")], ("--out",)),
    ("evaluate --runs", lambda f: ["evaluate", str(f.plan), "--runs", "0", "--out", f.out()], ("--runs",)),
    ("evaluate --seed", lambda f: ["evaluate", str(f.plan), "--seed", "x", "--out", f.out()], ("--seed",)),
    # quick's beacons lie 30 m below the AUV: each d_max is read as the scenario's, before any planning
    ("evaluate --d-max", lambda f: ["evaluate", "quick", "--d-max", "300", "20", "--out", f.out()],
     ("--d-max", "'usbl.d_max_m'", "20 m")),
    ("evaluate --d-max with a plan file", lambda f: ["evaluate", str(f.plan), "--d-max", "300", "--out", f.out()],
     ("--d-max", "plan")),
    ("evaluate --methods", lambda f: ["evaluate", str(f.plan), "--methods", "guess", "--out", f.out()],
     ("--methods",)),
    ("evaluate --curve-runs", lambda f: ["evaluate", str(f.plan), "--curve-runs", "-1", "--out", f.out()],
     ("--curve-runs",)),
    ("evaluate --delta", lambda f: ["evaluate", str(f.plan), "--delta", "2", "--out", f.out()], ("--delta",)),
    ("evaluate --epsilon", lambda f: ["evaluate", str(f.plan), "--epsilon", "nan", "--out", f.out()],
     ("--epsilon",)),
    # gateway: every flag
    ("gateway --config", lambda f: ["gateway", "--config", str(f.root / "nowhere.toml")], ("nowhere.toml",)),
    ("gateway --t0", lambda f: ["gateway", "--config", str(f.gateway), "--t0", "nan"], ("--t0",)),
    ("gateway --scale", lambda f: ["gateway", "--config", str(f.gateway), "--scale", "0"], ("--scale",)),
    ("gateway --lockstep", lambda f: ["gateway", "--config", str(f.gateway), "--lockstep", "sim_usv"],
     ("lockstep",)),
    ("gateway --log-level", lambda f: ["gateway", "--config", str(f.gateway), "--log-level", "LOUD"],
     ("--log-level",)),
    ("gateway --foxglove", lambda f: ["gateway", "--config", str(f.gateway), "--foxglove", "70000"],
     ("--foxglove",)),
    ("gateway --no-record", lambda f: ["gateway", "--config", str(f.gateway), "--no-record=1"], ("--no-record",)),
    # replay: every flag
    ("replay recording", lambda f: ["replay", str(f.root / "nowhere.mcap"), "--out", f.out()], ("nowhere.mcap",)),
    ("replay --out", lambda f: ["replay", str(f.root / "nowhere.mcap"), "--out", str(f.a_file / "sub")],
     ("--out",)),
    ("replay --no-progress", lambda f: ["replay", str(f.root / "nowhere.mcap"), "--no-progress=1"],
     ("--no-progress",)),
    ("replay --set", lambda f: ["replay", str(f.root / "nowhere.mcap"), "--set", "sigma=1", "--out", f.out()],
     ("--set", "sigma=1", "filter.FIELD=VALUE")),
    # demo: every flag (nothing is started: see the fixture below)
    ("demo --out", lambda f: ["demo", "--out", str(f.a_file / "sub")], ("--out",)),
    ("demo --scale", lambda f: ["demo", "--scale", "-inf", "--out", f.out()], ("--scale",)),
    ("demo --realtime", lambda f: ["demo", "--realtime=1", "--out", f.out()], ("--realtime",)),
    ("demo --seed", lambda f: ["demo", "--seed", "1.5", "--out", f.out()], ("--seed",)),
    ("demo --devices", lambda f: ["demo", "--devices", "real", "--out", f.out()], ("--devices", "real-protocols")),
    ("demo --d-max", lambda f: ["demo", "--d-max", "25", "--out", f.out()], ("--d-max", "'usbl.d_max_m'", "30 m")),
    ("demo --no-beacons", lambda f: ["demo", "--no-beacons=1", "--out", f.out()], ("--no-beacons",)),
    ("demo --no-progress", lambda f: ["demo", "--no-progress=1", "--out", f.out()], ("--no-progress",)),
    ("demo --can", lambda f: ["demo", "--can", "socketcan", "--out", f.out()], ("--can",)),
    ("demo --insecure", lambda f: ["demo", "--insecure=yes", "--out", f.out()], ("--insecure",)),
    ("demo --foxglove", lambda f: ["demo", "--foxglove", "-1", "--out", f.out()], ("--foxglove",)),
    ("demo --no-foxglove", lambda f: ["demo", "--no-foxglove=1", "--out", f.out()], ("--no-foxglove",)),
]


@pytest.fixture
def nothing_starts(monkeypatch: pytest.MonkeyPatch) -> None:
    """A bad flag that slipped through must fail here, not re-execute pytest or fly a demo."""
    import gateway.demo

    def refuse(*_: Any, **__: Any) -> Any:
        raise AssertionError("the command went on past a bad value")

    monkeypatch.setattr(netns, "reexec_isolated", refuse)
    monkeypatch.setattr(cli, "_demo_behind_relay", refuse)
    monkeypatch.setattr(gateway.demo, "run_demo", refuse)
    monkeypatch.setattr("gateway.service.run_gateway", refuse)


def _one_bad_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    started = time.monotonic()
    code = cli.main(argv)
    elapsed = time.monotonic() - started
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert elapsed < LIMIT_S, f"{elapsed:.1f} s"
    return err


@pytest.mark.timeout(LIMIT_S)
@pytest.mark.parametrize("argv, names", [pytest.param(argv, names, id=name) for name, argv, names in CASES])
def test_a_bad_value_is_one_line_naming_it(argv: Argv, names: tuple[str, ...], files: Files,
                                           nothing_starts: None, capsys: pytest.CaptureFixture[str]) -> None:
    err = _one_bad_line(argv(files), capsys)
    for name in names:
        assert name in err, err


def test_every_flag_has_a_row() -> None:
    """The table above misses no flag of the five commands (a new flag needs its bad value)."""
    import argparse

    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    rows = [name.removeprefix("issue: ") for name, _, _ in CASES]
    for command in ("plan", "evaluate", "gateway", "replay", "demo"):
        for action in sub.choices[command]._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            flag = action.option_strings[-1] if action.option_strings else action.dest
            assert any(row.startswith(f"{command} {flag}") for row in rows), f"no bad value tried for {command} {flag}"


def test_the_rows_fail_for_their_bad_value(files: Files, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """The same files with good values pass the checks (the rows do not fail for a broken base)."""
    assert cli.main(["plan", "quick", "--d-max", "50", "--decoys", "3", "--out", str(tmp_path / "p")]) == 0
    Plan.read(tmp_path / "p" / "plan.json")
    Plan.read(files.plan)
    capsys.readouterr()


# --------------------------------------------------------------------------
# drawn values

_BREAKING = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e-300, 1e300, -1e300]


def _number(good: st.SearchStrategy[float]) -> st.SearchStrategy[float | None]:
    # mostly absent or plausible, so that a fair share of the draws plans; else a breaking number
    return st.one_of(st.none(), st.none(), st.none(), good, good, st.sampled_from(_BREAKING),
                     st.floats(allow_nan=True, allow_infinity=True))


FLAGS: dict[str, st.SearchStrategy[Any]] = {
    "--d-max": _number(st.floats(20.0, 3000.0)),
    "--eta": _number(st.floats(0.0, 1.2)),
    "--overlap": _number(st.floats(0.0, 0.95)),
    "--margin": _number(st.floats(0.0, 500.0)),
    "--max-error": _number(st.floats(2.0, 500.0)),
    "--direction-deg": _number(st.floats(-400.0, 400.0)),
    "--decoys": st.one_of(st.none(), st.none(), st.integers(-5, 120), st.integers(-(2**70), 2**70)),
    "--seed": st.one_of(st.none(), st.none(), st.integers(-5, 2**64), st.integers(-(2**70), 2**70)),
}


@settings(max_examples=20, deadline=timedelta(seconds=LIMIT_S),
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(values=st.fixed_dictionaries(FLAGS), no_beacons=st.booleans(), on_track=st.booleans())
def test_drawn_flag_values_end_in_a_plan_or_one_line(values: dict[str, Any], no_beacons: bool, on_track: bool,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["plan", "quick", *(f"{flag}={value!r}" for flag, value in values.items() if value is not None)]
    argv += ["--no-beacons"] * no_beacons + ["--on-track"] * on_track
    with tempfile.TemporaryDirectory() as out:
        code = cli.main([*argv, "--out", out])
        captured = capsys.readouterr()
        assert code in (0, 2), (argv, captured.err)
        event(f"exit {code}")
        if code == 2:
            assert "Traceback" not in captured.err
            assert len(captured.err.strip().splitlines()) == 1, captured.err
        else:
            plan = Plan.read(Path(out) / "plan.json")  # what the gateway would load
            assert plan.scenario == "quick"
