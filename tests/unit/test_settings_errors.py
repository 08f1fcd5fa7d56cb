"""Every configuration reader, through its command line: a bad file gets one line naming the field, exit 2.

One table of bad files per reader (the gateway's TOML, the two simulators'
TOML, the filter parameters inside a plan, a scenario): a wrong type, a
missing field, an unknown field and an out-of-range value each.
"""

from __future__ import annotations

import copy
import json
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from gateway.cli import main as auvgw
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from protocols.settings import Reader, SettingsError, dumps_toml
from sim_usv.__main__ import UsvSimConfig
from sim_usv.__main__ import main as sim_usv
from sim_vehicle.__main__ import AuvSimConfig
from sim_vehicle.__main__ import main as sim_vehicle

DELETE = object()

GATEWAY: dict[str, Any] = {"version": 1, "vehicle_id": "auv1", "plan": "plan.json",
                           "can": {"interface": "virtual", "channel": "x"},
                           "zenoh": {"listen": ["tcp/127.0.0.1:7447"]},
                           "mavlink": {"auv_url": "udpout:127.0.0.1:14550"}}
SIM_AUV: dict[str, Any] = {"version": 1, "mavlink_url": "udpin:127.0.0.1:14550", "origin": [43.2, 5.3],
                           "depth_m": 30.0, "sensors": {"dvl_rate_hz": 5.0}, "usbl": {"d_max_m": 120.0}}
SIM_USV: dict[str, Any] = {"version": 1, "mavlink_url": "udpin:127.0.0.1:14560", "origin": [43.2, 5.3],
                           "water_depth_m": 60.0}

# (reader, dotted field, new value or DELETE, what the message must name)
CASES: list[tuple[str, str, Any, str]] = [
    ("gateway", "upload_attempts", "five", "upload_attempts"),
    ("gateway", "vehicle_id", DELETE, "vehicle_id"),
    ("gateway", "mavlink.auv_ulr", "udpout:127.0.0.1:1", "mavlink.auv_ulr"),
    ("gateway", "mavlink.usv_system", 300, "mavlink.usv_system"),
    ("gateway", "mavlink.usv_system", 1, "mavlink.usv_system"),  # two autopilots at system 1
    ("gateway", "sensor_latency_s.DVL_VELOCTY", 0.1, "sensor_latency_s.DVL_VELOCTY"),
    ("sim_vehicle", "depth_m", "deep", "depth_m"),
    ("sim_vehicle", "usbl.d_max_m", DELETE, "usbl.d_max_m"),
    ("sim_vehicle", "sensors.gyro_bias", 0.1, "sensors.gyro_bias"),
    ("sim_vehicle", "sensors.dvl_rate_hz", 0.0, "sensors.dvl_rate_hz"),
    ("sim_usv", "origin", [43.2], "origin"),
    ("sim_usv", "mavlink_url", DELETE, "mavlink_url"),
    ("sim_usv", "speed_kn", 4.0, "speed_kn"),
    ("sim_usv", "beacon_slots", 0, "beacon_slots"),
    ("filter", "filter_params.sigma_d", "0.05", "filter_params.sigma_d"),
    ("filter", "filter_params", DELETE, "filter_params"),
    ("filter", "filter_params.gate_probabilty", 0.99, "filter_params.gate_probabilty"),
    ("filter", "filter_params.gate_probability", 1.5, "filter_params.gate_probability"),
    ("scenario", "auv.depth_m", "30", "auv.depth_m"),
    ("scenario", "usbl.d_max_m", DELETE, "usbl.d_max_m"),
    ("scenario", "sonar.swath", 75.0, "sonar.swath"),
    ("scenario", "sonar.lane_overlap", 0.95, "sonar.lane_overlap"),
]


def _mutate(data: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    out = copy.deepcopy(data)
    *tables, key = dotted.split(".")
    node = out
    for t in tables:
        node = node.setdefault(t, {})
    if value is DELETE:
        del node[key]
    else:
        node[key] = value
    return out


@pytest.fixture(scope="module")
def plan_json(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    path = tmp_path_factory.mktemp("plan") / "plan.json"
    make_plan(load_scenario("quick"), seed=0).write(path)
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def _run(reader: str, data: dict[str, Any], tmp: Path) -> int:
    if reader == "filter":
        (tmp / "plan.json").write_text(json.dumps(data))
        return auvgw(["evaluate", str(tmp / "plan.json"), "--runs", "2", "--out", str(tmp / "ev")])
    path = tmp / "config.toml"
    path.write_text(dumps_toml(data))
    run: Callable[[list[str]], int] = {
        "gateway": lambda p: auvgw(["gateway", "--config", *p]),
        "sim_vehicle": lambda p: sim_vehicle(["--config", *p, "--t0", "0"]),
        "sim_usv": lambda p: sim_usv(["--config", *p, "--t0", "0"]),
        "scenario": lambda p: auvgw(["plan", *p, "--out", str(tmp / "out")]),
    }[reader]
    return run([str(path)])


def _base(reader: str, plan_json: dict[str, Any]) -> dict[str, Any]:
    if reader == "filter":
        return plan_json
    if reader == "scenario":
        return tomllib.loads((resources.files("gateway.planning") / "scenarios" / "quick.toml").read_text())
    return {"gateway": GATEWAY, "sim_vehicle": SIM_AUV, "sim_usv": SIM_USV}[reader]


@pytest.mark.parametrize("reader, field, value, named", CASES)
def test_a_bad_file_is_one_line_naming_the_field(reader: str, field: str, value: Any, named: str,
                                                 plan_json: dict[str, Any], tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    data = _mutate(_base(reader, plan_json), field, value)
    assert _run(reader, data, tmp_path) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"'{named}'" in err, err
    assert "Traceback" not in err


def test_the_bases_are_valid(tmp_path: Path) -> None:
    """The tables above fail for the planted fault, not for a broken base."""
    for name, data, cls in (("auv", SIM_AUV, AuvSimConfig), ("usv", SIM_USV, UsvSimConfig)):
        path = tmp_path / f"{name}.toml"
        path.write_text(dumps_toml(data))
        cls.read(path)
    from gateway.config import parse_config
    assert parse_config(GATEWAY).mavlink.auv_url == "udpout:127.0.0.1:14550"


def test_toml_written_reads_back_identical() -> None:
    data = {"a": 1, "b": 2.5, "c": "x\"y", "d": [1.0, 2.0], "e": True, "t": {"u": {"v": [[1, 2], [3, 4]]}, "w": 0}}
    assert tomllib.loads(dumps_toml(data)) == data


@pytest.mark.parametrize("value, problem", [
    (float("nan"), "finite"), (True, "number"), ("1", "number"), (10**400, "out of range"), (-1.0, "[0, 5]"),
])
def test_a_number_is_checked_before_it_is_converted(value: Any, problem: str) -> None:
    with pytest.raises(SettingsError, match=rf"src: field 't\.x' .*{problem[:6]}"):
        Reader({"x": value}, "src", "t").number("x", lo=0.0, hi=5.0)


@pytest.mark.parametrize("module, cls", [("sim_vehicle.__main__", AuvSimConfig), ("sim_usv.__main__", UsvSimConfig)])
def test_the_documented_example_is_a_valid_file(module: str, cls: Any, tmp_path: Path) -> None:
    """``--help`` shows an example file: it must read (and say what it says)."""
    import importlib
    doc = importlib.import_module(module).__doc__ or ""
    block = doc.split("the default shown):", 1)[1].split("\n\n")[1]
    example = "\n".join(line[4:] for line in block.splitlines())
    path = tmp_path / "example.toml"
    path.write_text(example)
    config = cls.read(path)
    assert config.origin == (43.2, 5.3)


def test_the_readmes_configuration_examples_are_valid(tmp_path: Path) -> None:
    from gateway.config import load_config
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    blocks = [b.split("```", 1)[0] for b in readme.split("```toml\n")[1:]]
    readers = {"plan = ": load_config, "water_depth_m": UsvSimConfig.read, "depth_m": AuvSimConfig.read}
    checked = 0
    for i, block in enumerate(blocks):
        path = tmp_path / f"block{i}.toml"
        path.write_text(block)
        for marker, read in readers.items():
            if marker in block:
                read(path)  # type: ignore[operator]
                checked += 1
                break
    assert checked == 3
