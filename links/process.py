"""Process lifecycle shared by the gateway and the simulators.

Each process runs one coroutine until SIGINT or SIGTERM, then lets it wind
down (leaving every async context: tasks cancelled, sockets closed, goodbyes
said) and prints its summary as one JSON line before exiting 0.
"""

from __future__ import annotations

import asyncio
import json
import signal
from collections.abc import Awaitable, Callable
from typing import Any


def run_until_signalled(body: Callable[[asyncio.Event], Awaitable[dict[str, Any]]]) -> int:
    async def runner() -> dict[str, Any]:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        return await body(stop)

    summary = asyncio.run(runner())
    print(json.dumps({"summary": summary}), flush=True)
    return 0


def ready_line(**fields: Any) -> None:
    """The readiness signal a launcher waits for: one JSON line on stdout."""
    print(json.dumps({"ready": True, **fields}), flush=True)
