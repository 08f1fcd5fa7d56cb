"""Guard for python-can's udp_multicast transport: loopback-only network namespaces.

Multicast sent from the host's own network namespace would leave the machine.
The udp_multicast bus is only opened inside a private namespace holding just
the loopback device (``unshare --net``, then lo up with a multicast route),
which ``reexec_isolated`` sets up.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys

SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"
ENV_MARK = "AUVGW_NETNS"


class NamespaceError(RuntimeError):
    pass


def interfaces() -> set[str]:
    return {name for _, name in socket.if_nameindex()}


def is_isolated() -> bool:
    """True when the only network interface of this process's namespace is loopback."""
    return interfaces() == {"lo"}


def require_isolated(interface: str) -> None:
    """Refuse to open a multicast CAN bus outside an isolated namespace."""
    if interface == "udp_multicast" and not is_isolated():
        raise NamespaceError(
            "refusing to open python-can's udp_multicast bus: this network namespace has "
            f"interfaces {sorted(interfaces())}, so multicast could leave the machine. Run inside "
            "a loopback-only namespace (`auvgw netns -- CMD`, or `unshare --net` with "
            f"`{SETUP}`), or use interface=socketcan with vcan0 on a Linux host."
        )


def isolated_command(argv: list[str]) -> list[str]:
    """``argv`` wrapped to run in a fresh loopback-only namespace."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        raise NamespaceError("`unshare` and `ip` (util-linux, iproute2) are needed to isolate the CAN bus")
    return ["unshare", "--net", "sh", "-c", f'{SETUP} && exec "$@"', "sh", *argv]


def reexec_isolated(argv: list[str] | None = None) -> None:
    """Replace this process by itself inside an isolated namespace (no return)."""
    if is_isolated():
        return
    if os.environ.get(ENV_MARK):
        raise NamespaceError("re-executed into a namespace that is still not isolated")
    os.environ[ENV_MARK] = "1"
    cmd = isolated_command(argv if argv is not None else [sys.executable, *sys.argv])
    sys.stdout.flush()
    sys.stderr.flush()
    os.execvp(cmd[0], cmd)
