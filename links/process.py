"""Process lifecycle shared by the gateway and the simulators.

Each process runs one coroutine until SIGINT or SIGTERM, then lets it wind
down (leaving every async context: tasks cancelled, sockets closed, goodbyes
said) and prints its summary as one JSON line before exiting 0.
"""

from __future__ import annotations

import argparse
import asyncio
import ctypes
import json
import logging
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

from links.clock import ClockConfig
from protocols.settings import SettingsError, flag_number

ProcessBody = Callable[[asyncio.Event], Awaitable[dict[str, Any]]]
ConfigT = TypeVar("ConfigT")

MAX_SCALE = 1000.0  # mission seconds per wall second: beyond it a free-running simulator cannot keep up


def run_until_signalled(body: ProcessBody) -> int:
    async def runner() -> dict[str, Any]:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        return await body(stop)

    summary = asyncio.run(runner())
    print(json.dumps({"summary": summary}), flush=True)
    return 0


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """For ``preexec_fn``: the child gets SIGTERM when the process that started it dies, however it
    dies (a SIGKILLed launcher must not leave a gateway and two simulators running in lockstep on
    their own). Linux only; elsewhere nothing."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def ready_line(**fields: Any) -> None:
    """The readiness signal a launcher waits for: one JSON line on stdout."""
    print(json.dumps({"ready": True, **fields}), flush=True)


def add_clock_arguments(parser: argparse.ArgumentParser, t0_required: bool = True) -> None:
    """The mission clock's command line, the same on every process of a run."""
    # checked as the settings reader checks a file's number: a NaN epoch or scale would run, on nonsense
    parser.add_argument("--t0", type=flag_number(0.0), required=t0_required, default=None,
                        help="mission epoch, wall-clock seconds (the same on every process)")
    parser.add_argument("--scale", type=flag_number(0.0, MAX_SCALE, lo_open=True), default=1.0,
                        help="mission seconds per wall second (1: real time)")
    parser.add_argument("--lockstep", default="", metavar="NAME,NAME,...",
                        help="run in lockstep with these processes (simulation only; this one included)")


def clock_config(args: argparse.Namespace, name: str) -> ClockConfig:
    """The parsed clock arguments; raises ValueError with a message for the user."""
    t0 = args.t0 if args.t0 is not None else time.time()
    lockstep = tuple(n for n in args.lockstep.split(",") if n)
    return ClockConfig(t0, args.scale, lockstep, name)


def simulator_main(name: str, description: str | None, read: Callable[[Path], ConfigT],
                   body: Callable[[ConfigT, ClockConfig], ProcessBody], argv: list[str] | None) -> int:
    """A simulator process: ``--config FILE`` and the clock flags, then ``body`` until signalled. A bad
    file or flag is one line on stderr and exit 2, before any socket is opened."""
    parser = argparse.ArgumentParser(prog=name, description=description,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, required=True)
    add_clock_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    try:
        config = read(args.config)
        clock = clock_config(args, name)
    except (SettingsError, ValueError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    return run_until_signalled(body(config, clock))
