"""The package layers of docs/architecture.md, enforced: who may import whom.

Read from the source with ``ast`` (every import statement, also those inside
functions), so a forbidden import fails here before it can form a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("protocols", "links", "gateway", "sim_vehicle", "sim_usv", "drivers")

# Package (or module prefix) -> the prefixes of ours it may import. The most specific entry wins.
ALLOWED: dict[str, tuple[str, ...]] = {
    "protocols": ("protocols",),
    "links": ("protocols", "links"),
    # the filter's maths is pure: no I/O, no planner
    "gateway.nav": ("protocols", "gateway.nav"),
    "gateway": ("protocols", "links", "gateway"),
    # the command line starts the device drivers (``auvgw driver ...``); nothing else of the gateway sees them
    "gateway.cli": ("protocols", "links", "gateway", "drivers"),
    # a device driver turns a device's protocol into our frames: codecs and buses only
    "drivers": ("protocols", "links", "drivers"),
    # the Monte Carlo draws the simulator's own sensor errors, batched (an explicit dependency:
    # the estimator must not be the noise's model by construction)
    "gateway.evaluation": ("protocols", "links", "gateway", "sim_vehicle.batch"),
    "sim_vehicle": ("protocols", "links", "sim_vehicle"),
    # the boat shares the AUV simulator's autopilot and kinematics, nothing else of it
    "sim_usv": ("protocols", "links", "sim_usv", "sim_vehicle.autopilot", "sim_vehicle.dynamics"),
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return [(line, name) for line, name in found if name.split(".")[0] in OURS]


def _rule(module: str) -> tuple[str, ...]:
    best = max((key for key in ALLOWED if module == key or module.startswith(key + ".")), key=len)
    return ALLOWED[best]


def _allowed(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _violations() -> list[str]:
    out = []
    for package in OURS:
        for path in sorted((ROOT / package).rglob("*.py")):
            module = _module_name(path)
            prefixes = _rule(module)
            out += [f"{path.relative_to(ROOT)}:{line} imports {name}" for line, name in _imports(path)
                    if not _allowed(name, prefixes)]
    return out


def test_every_import_respects_the_layers() -> None:
    assert _violations() == []


def test_the_simulators_never_import_the_gateway() -> None:
    for package in ("sim_vehicle", "sim_usv"):
        for path in (ROOT / package).rglob("*.py"):
            assert not [n for _, n in _imports(path) if n.split(".")[0] == "gateway"], path


@pytest.mark.parametrize("module, name", [
    ("sim_vehicle.autopilot", "gateway.service.Gateway"),
    ("sim_usv.__main__", "sim_vehicle.sensors.Sensors"),
    ("gateway.nav.fusion", "links.clock.MissionClock"),
    ("protocols.mission", "links.bridge.ThreadBridge"),
    ("links.can_port", "gateway.config.GatewayConfig"),
    ("drivers.dvl_a50", "gateway.service.Gateway"),
    ("gateway.service", "drivers.dvl_a50.A50Driver"),
])
def test_the_rule_catches_a_planted_import(module: str, name: str) -> None:
    assert not _allowed(name, _rule(module))
