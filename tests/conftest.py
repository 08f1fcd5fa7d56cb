"""Shared fixtures: every test must leave no process or socket behind."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from links import netns


def _children() -> list[str]:
    me = str(os.getpid())
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        # the command may contain spaces and parentheses: split after the last ')'
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[1] == me and fields[0] != "Z":
            found.append(f"{pid} {stat[stat.index('(') + 1:stat.rindex(')')]}")
    return found


def _sockets() -> int:
    count = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            count += os.readlink(f"/proc/self/fd/{fd}").startswith("socket:")
        except OSError:
            pass
    return count


@pytest.fixture(autouse=True)
def no_leftovers() -> Iterator[None]:
    sockets = _sockets()
    yield
    left = _children()
    assert not left, f"test left processes behind: {left}"
    now = _sockets()
    assert now <= sockets, f"test left {now - sockets} socket(s) open"


@pytest.fixture
def isolated_netns() -> None:
    """Tests that open python-can's udp_multicast bus need the loopback-only namespace."""
    if not netns.is_isolated():
        pytest.fail("this test opens a multicast CAN bus: run the suite as "
                    "`auvgw netns -- python -m pytest` (see README)")
