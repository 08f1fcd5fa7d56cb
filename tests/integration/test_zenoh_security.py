"""Zenoh TLS, users and access control between real sessions on loopback (links/zenoh_port.py).

The gateway side is a ``ZenohPort`` configured as the launcher configures the
gateway (a TLS listener presenting its certificate, admitting the users of
its dictionary, enforcing the run's access control) and subscribed to the
AUV's USBL pings. The real USBL driver (sim_vehicle's identity) publishes
pings throughout, so every trial has a positive control: the window in which
an intruder's pings could have arrived is the one in which the driver's did.

Intruders: a plain TCP session, a TLS session without credentials, the
observer's certificate with a wrong password, the driver's own password and
name on a certificate from another CA; and, authenticated, the USV and the
observer, who may talk but not publish pings (nor the observer anything).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from contextlib import AsyncExitStack, asynccontextmanager
from pathlib import Path
from typing import Any

import pytest

from gateway.launcher import RunSecrets, zenoh_publishers
from links.security import CertificateAuthority, write_secret
from links.zenoh_port import ZenohConfig, ZenohPort, free_tcp_port
from protocols.acoustic import beacon_deployed_key, usbl_ping_key
from protocols.settings import Reader
from protocols.telemetry import STATUS_KEY, truth_key

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

VEHICLE, USV = "auv1", "usv1"
PING, DEPLOYED = usbl_ping_key(VEHICLE), beacon_deployed_key(USV)
CONTROL_SAMPLES = 5  # driver pings the gateway must receive while the intruder keeps publishing
PUBLISH_PERIOD_S = 0.05
TRIAL_TIMEOUT_S = 20.0

Table = dict[str, Any]


class Run:
    """One run's secrets (made as the launcher makes them) and the gateway's endpoint."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.secrets = RunSecrets.make(out)
        self.port = free_tcp_port()
        self.endpoint = f"tls/127.0.0.1:{self.port}"

    def table(self, user: str, listen: bool = False, connect: tuple[int, ...] | None = None,
              also_listen: int | None = None) -> Table:
        """``user``'s [zenoh] table: the gateway's listener, or a peer connecting to it (or to ``connect``)."""
        ports = (self.port,) if connect is None else connect
        plain = {"listen": [f"tcp/127.0.0.1:{p}" for p in ([self.port] if listen else []) + (
                     [also_listen] if also_listen else [])],
                 "connect": [] if listen else [f"tcp/127.0.0.1:{p}" for p in ports]}
        return self.secrets.secure_zenoh(plain, user, zenoh_publishers(VEHICLE, USV))

    def config(self, table: Table) -> ZenohConfig:
        return ZenohConfig.read(Reader(table, "test zenoh"), self.out)


@pytest.fixture
def run(tmp_path: Path) -> Run:
    return Run(tmp_path)


@asynccontextmanager
async def publishing(port: ZenohPort, samples: list[tuple[str, bytes]]) -> AsyncIterator[None]:
    """Publish ``samples`` over and over (numbered) until the block ends."""
    async def loop() -> None:
        n = 0
        while True:
            for key, payload in samples:
                port.put(key, payload + b" %d" % n)
            n += 1
            await asyncio.sleep(PUBLISH_PERIOD_S)  # a publication rate, not a readiness wait
    task = asyncio.create_task(loop(), name="publisher")
    try:
        yield
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


async def collect_until(subs: list[Any], done: Callable[[list[bytes]], bool]) -> list[bytes]:
    """Everything the subscriptions receive until ``done(received)``."""
    got: list[bytes] = []
    queue: asyncio.Queue[bytes] = asyncio.Queue()

    async def pump(sub: Any) -> None:
        while True:
            queue.put_nowait((await sub.get())[1])
    async with asyncio.timeout(TRIAL_TIMEOUT_S), asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(pump(s)) for s in subs]
        while not done(got):
            got.append(await queue.get())
        for t in tasks:
            t.cancel()
    return got


def count(got: list[bytes], prefix: bytes) -> int:
    return sum(p.startswith(prefix) for p in got)


async def trial(run: Run, intruder: ZenohConfig, intruder_samples: list[tuple[str, bytes]],
                keys: tuple[str, ...] = (PING,), until: bytes = b"driver") -> tuple[list[bytes], int, int]:
    """The gateway listening, the intruder publishing, then the driver: what the gateway got, its peers."""
    async with AsyncExitStack() as stack:
        gateway = await stack.enter_async_context(ZenohPort(run.config(run.table("gateway", listen=True))))
        subs = [gateway.subscribe(k) for k in keys]
        bad = await stack.enter_async_context(ZenohPort(intruder))
        await stack.enter_async_context(publishing(bad, intruder_samples))
        driver = await stack.enter_async_context(ZenohPort(run.config(run.table("sim_vehicle"))))
        await stack.enter_async_context(publishing(driver, [(PING, b"driver")]))
        got = await collect_until(subs, lambda g: count(g, until) >= CONTROL_SAMPLES)
        return got, gateway.peers(), bad.peers()


async def test_the_driver_alone_gets_its_pings_through(run: Run) -> None:
    """The positive control on its own: the secure configuration works at all."""
    got, gateway_peers, _ = await trial(run, run.config(run.table("sim_vehicle")), [(PING, b"driver-2")])
    assert count(got, b"driver") >= CONTROL_SAMPLES and gateway_peers == 2


def intruders(run: Run) -> dict[str, ZenohConfig]:
    out = run.out
    gw = f"tls/127.0.0.1:{run.port}"
    wrong = write_secret(out / "wrong.password", "not-the-password\n")
    observer_wrong_password = run.table("observer")
    observer_wrong_password["auth"] = {**observer_wrong_password["auth"], "password_file": str(wrong)}
    # the driver's own name and stolen password, on a certificate its attacker signed
    rogue = CertificateAuthority(out / "rogue", "rogue CA").issue("sim_vehicle")
    stolen = run.table("sim_vehicle")
    stolen["tls"] = {**stolen["tls"], "certificate": str(rogue.certificate), "private_key": str(rogue.private_key)}
    return {
        "plain tcp": run.config({"connect": [f"tcp/127.0.0.1:{run.port}"]}),
        "tls, no credentials": run.config({"connect": [gw], "tls": {
            "root_ca_certificate": run.table("observer")["tls"]["root_ca_certificate"], "mutual": False}}),
        "observer, wrong password": run.config(observer_wrong_password),
        "driver's password, rogue certificate": run.config(stolen),
    }


@pytest.mark.parametrize("who", ["plain tcp", "tls, no credentials", "observer, wrong password",
                                 "driver's password, rogue certificate"])
async def test_an_unauthenticated_session_cannot_connect_nor_deliver_a_ping(run: Run, who: str) -> None:
    got, gateway_peers, intruder_peers = await trial(run, intruders(run)[who], [(PING, b"intruder")])
    assert count(got, b"driver") >= CONTROL_SAMPLES  # the window was open: the driver got through
    assert count(got, b"intruder") == 0
    assert intruder_peers == 0 and gateway_peers == 1  # the driver only


@pytest.mark.parametrize("who", ["sim_usv", "observer"])
async def test_an_authenticated_peer_without_the_right_cannot_publish_a_ping(run: Run, who: str) -> None:
    """Connected and admitted, and still its pings never reach the gateway: the access control's doing."""
    samples = [(PING, b"intruder"), (DEPLOYED, b"deployed")]
    until = b"deployed" if who == "sim_usv" else b"driver"  # the USV may announce deployments: its control
    got, gateway_peers, intruder_peers = await trial(run, run.config(run.table(who)), samples, (PING, DEPLOYED),
                                                     until)
    assert gateway_peers == 2 and intruder_peers >= 1  # admitted: TLS and password are fine
    assert count(got, b"intruder") == 0
    assert count(got, b"deployed") == (CONTROL_SAMPLES if who == "sim_usv" else 0)  # the observer only listens


async def test_only_the_gateway_publishes_what_the_observer_reads_as_gateway_output(run: Run) -> None:
    """Enforced where it is consumed: the observer's own access control refuses the driver's forgery.

    The forger has a link of its own to the observer (peers do not forward for
    each other), proven by its truth samples, which the observer accepts.
    """
    observer_port = free_tcp_port()
    truth = truth_key(VEHICLE)
    async with AsyncExitStack() as stack:
        gateway = await stack.enter_async_context(ZenohPort(run.config(run.table("gateway", listen=True))))
        observer = await stack.enter_async_context(
            ZenohPort(run.config(run.table("observer", also_listen=observer_port))))
        subs = [observer.subscribe(STATUS_KEY), observer.subscribe(truth)]
        forger = await stack.enter_async_context(
            ZenohPort(run.config(run.table("sim_vehicle", connect=(observer_port,)))))
        await stack.enter_async_context(publishing(forger, [(STATUS_KEY, b"forged"), (truth, b"truth")]))
        await stack.enter_async_context(publishing(gateway, [(STATUS_KEY, b"gateway")]))
        got = await collect_until(subs, lambda g: min(count(g, b"gateway"), count(g, b"truth")) >= CONTROL_SAMPLES)
    assert count(got, b"forged") == 0
