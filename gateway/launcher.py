"""Starting the three processes on real links, and stopping them cleanly.

Used by ``auvgw demo`` and by the integration tests. Each process gets its
configuration file, the shared mission epoch ``t0`` and time ``scale``; the
launcher waits for each one's readiness line (printed once its links are
up) and on exit sends SIGTERM, collects each summary line and the exit code,
and kills nothing that shut down properly.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from gateway.planning.plan import Plan
from gateway.planning.scenario import Scenario
from links.process import die_with_parent
from links.security import CertificateAuthority, dictionary_text, new_password, new_signing_key, write_secret
from links.zenoh_port import ZenohConfig, free_tcp_port
from protocols.acoustic import beacon_deployed_key, usbl_ping_key
from protocols.settings import Reader, dumps_toml
from protocols.telemetry import truth_key

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 15.0
CAN_GROUP = "239.74.163.2"
AUV_MAX_TURN_RATE_DPS = 6.0
PARTICIPANTS = ("gateway", "sim_vehicle", "sim_usv")


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def endpoint(port: int, tls: bool = False) -> str:
    return f"{'tls' if tls else 'tcp'}/127.0.0.1:{port}"


#: Every Zenoh identity of a run: a user (password) and a certificate's common name each.
ZENOH_USERS = ("gateway", "sim_vehicle", "sim_usv", "observer")
SECRETS_DIR = "secrets"  # inside the run's output folder, mode 0700


def zenoh_publishers(vehicle_id: str, usv_id: str) -> dict[str, list[str]]:
    """Who alone may publish on what, in a run (``[zenoh.access.publishers]`` of every process)."""
    return {
        usbl_ping_key(vehicle_id): ["sim_vehicle"],  # the USBL driver: the pings the gateway fuses
        "gateway/**": ["gateway"],  # the gateway's outputs (status, estimate)
        beacon_deployed_key(usv_id): ["sim_usv"],  # where the beacons are (the gateway trusts this)
        truth_key(vehicle_id): ["sim_vehicle"], truth_key(usv_id): ["sim_usv"],
        "**": ["gateway", "sim_vehicle", "sim_usv"],  # the observer only listens
    }


@dataclass(frozen=True)
class RunSecrets:
    """A run's key material, made fresh into ``out/secrets`` (keys and passwords 0600, folder 0700).

    One MAVLink signing key per vehicle (its autopilot and the gateway share
    it); a CA and, per Zenoh identity, a certificate, its key and a password;
    the dictionary of every identity's password, which each listener admits.
    """

    folder: Path
    ca: Path
    keys: dict[str, Path]  # "auv", "usv": MAVLink key files
    zenoh: dict[str, dict[str, Any]]  # identity -> its [zenoh.tls] and [zenoh.auth] tables

    @classmethod
    def make(cls, out: Path) -> RunSecrets:
        folder = out / SECRETS_DIR
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        folder.chmod(0o700)
        keys = {v: write_secret(folder / f"{v}.key", new_signing_key()) for v in ("auv", "usv")}
        ca = CertificateAuthority(folder)
        passwords = {user: new_password() for user in ZENOH_USERS}
        dictionary = write_secret(folder / "zenoh_users.txt", dictionary_text(passwords))
        zenoh: dict[str, dict[str, Any]] = {}
        for user in ZENOH_USERS:
            identity = ca.issue(user)
            password = write_secret(folder / f"{user}.password", passwords[user] + "\n")
            zenoh[user] = {
                "tls": {"root_ca_certificate": cls._rel(out, ca.certificate),
                        "certificate": cls._rel(out, identity.certificate),
                        "private_key": cls._rel(out, identity.private_key)},
                "auth": {"user": user, "password_file": cls._rel(out, password),
                         "dictionary_file": cls._rel(out, dictionary)}}
        return cls(folder, ca.certificate, keys, zenoh)

    @staticmethod
    def _rel(out: Path, path: Path) -> str:
        return str(path.relative_to(out))  # the TOML files sit in `out`: paths relative to them

    def key_file(self, vehicle: str) -> str:
        return str(Path(SECRETS_DIR) / self.keys[vehicle].name)

    def secure_zenoh(self, table: dict[str, Any], user: str, publishers: dict[str, list[str]]) -> dict[str, Any]:
        """A ``[zenoh]`` table of the run made secure: TLS endpoints, ``user``'s credentials, the ACL."""
        tls = [e.replace("tcp/", "tls/", 1) for e in table["listen"]], [
            e.replace("tcp/", "tls/", 1) for e in table["connect"]]
        return {"listen": tls[0], "connect": tls[1], **self.zenoh[user],
                "access": {"users": list(ZENOH_USERS), "publishers": publishers}}


@dataclass
class Ports:
    zenoh_gateway: int
    zenoh_auv: int
    zenoh_usv: int
    zenoh_observer: int
    mavlink_auv: int
    mavlink_usv: int

    @classmethod
    def allocate(cls) -> Ports:
        tcp: set[int] = set()
        while len(tcp) < 4:
            tcp.add(free_tcp_port())
        udp: set[int] = set()
        while len(udp) < 2:
            udp.add(free_udp_port())
        a, b, c, d = sorted(tcp)
        e, f = sorted(udp)
        return cls(a, b, c, d, e, f)


@dataclass
class ManagedProcess:
    name: str
    proc: asyncio.subprocess.Process
    log_path: Path
    ready: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] | None = None
    returncode: int | None = None
    _reader: asyncio.Task[None] | None = None
    _ready_event: asyncio.Event = field(default_factory=asyncio.Event)

    async def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        while line := await self.proc.stdout.readline():
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(msg, dict) and msg.get("ready"):
                self.ready = msg
                self._ready_event.set()
            elif isinstance(msg, dict) and "summary" in msg:
                self.summary = msg["summary"]

    async def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> dict[str, Any]:
        waiter = asyncio.ensure_future(self._ready_event.wait())
        exited = asyncio.ensure_future(self.proc.wait())
        try:
            done, _ = await asyncio.wait({waiter, exited}, timeout=timeout,
                                         return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
            if not exited.done():
                exited.cancel()
        if not self._ready_event.is_set():
            tail = self.log_path.read_text()[-2000:] if self.log_path.exists() else ""
            why = "exited" if exited in done else f"not ready after {timeout:.0f} s"
            raise RuntimeError(f"{self.name} {why}; its log ends:\n{tail}")
        return self.ready

    async def stop(self, timeout: float = STOP_TIMEOUT_S) -> int:
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)
            try:
                await asyncio.wait_for(self.proc.wait(), timeout)
            except TimeoutError:
                log.error("%s did not stop within %.0f s; killing it", self.name, timeout)
                self.proc.kill()
                await self.proc.wait()
        if self._reader is not None:
            await self._reader
        self.returncode = self.proc.returncode
        return int(self.returncode or 0)


async def spawn(name: str, args: list[str], log_dir: Path) -> ManagedProcess:
    log_path = log_dir / f"{name}.log"
    log_file = log_path.open("w")
    try:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, *args, stdout=asyncio.subprocess.PIPE, stderr=log_file,
            stdin=asyncio.subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"},
            preexec_fn=die_with_parent)
    finally:
        log_file.close()
    managed = ManagedProcess(name, proc, log_path)
    managed._reader = asyncio.create_task(managed._read_stdout(), name=f"{name}-stdout")
    return managed


# Sensor time the gateway waits before fusing, with the DVL behind its driver: more than the driver's
# lag behind the IMU frames sim_vehicle puts on the bus directly. In lockstep the gateway reports as
# done only what every sensor has delivered (service.StreamProgress), so the simulation runs at most
# a window and a quantum (0.75 s) past the DVL's last frame plus its period (0.2 s): under 1 s.
DRIVER_REORDER_S = 1.5


@dataclass
class SystemConfig:
    """What the launcher writes for one run: every process's configuration."""

    out: Path
    scenario: Scenario
    plan: Plan
    scale: float
    seed: int
    ports: Ports = field(default_factory=Ports.allocate)
    can_interface: str = "udp_multicast"
    can_channel: str = CAN_GROUP
    vehicle_id: str = "auv1"
    usv_id: str = "usv1"
    start_vehicles: bool = True
    start_at_s: float | None = None
    lockstep: bool = False  # mission time advances only as fast as the slowest process
    # MAVLink 2 signing on both vehicles' links and Zenoh over TLS with users and access control,
    # with key material made fresh into out/secrets (once per SystemConfig); off: all in the clear
    secure: bool = False
    gateway_extra: dict[str, Any] = field(default_factory=dict)  # more top-level gateway.toml fields
    # "simulated": the simulators write CAN and Zenoh themselves; "real-protocols": sim_vehicle exposes its
    # DVL as a Water Linked A50 (TCP on 127.0.0.1) and the real driver (drivers/dvl_a50.py) bridges it to CAN
    devices: str = "simulated"
    dvl_a50_port: int = field(default_factory=lambda: free_tcp_port())
    usbl_s2c_port: int = field(default_factory=lambda: free_tcp_port())
    _secrets: RunSecrets | None = field(default=None, init=False, repr=False)

    def secrets(self) -> RunSecrets:
        """The run's key material, made on first use (by write() or observer_zenoh())."""
        if self._secrets is None:
            self._secrets = RunSecrets.make(self.out)
        return self._secrets

    @property
    def signing(self) -> bool:
        """The run's MAVLink links are signed (both vehicles and the gateway hold the keys)."""
        return self.secure

    def observer_zenoh(self) -> ZenohConfig:
        """The demo's (or a test's) observer: a Zenoh peer with its own, read-only, identity."""
        p = self.ports
        table: dict[str, Any] = {"listen": [endpoint(p.zenoh_observer)],
                                 "connect": [endpoint(port) for port in (p.zenoh_gateway, p.zenoh_auv, p.zenoh_usv)]}
        if self.secure:
            table = self.secrets().secure_zenoh(table, "observer", zenoh_publishers(self.vehicle_id, self.usv_id))
        return ZenohConfig.read(Reader(table, "observer zenoh"), self.out)

    def _make_secure(self, auv: dict[str, Any], usv: dict[str, Any], gateway: dict[str, Any]) -> None:
        secrets = self.secrets()
        publishers = zenoh_publishers(self.vehicle_id, self.usv_id)
        for table, user in ((auv, "sim_vehicle"), (usv, "sim_usv"), (gateway, "gateway")):
            table["zenoh"] = secrets.secure_zenoh(table["zenoh"], user, publishers)
        auv["key_file"] = secrets.key_file("auv")
        usv["key_file"] = secrets.key_file("usv")
        gateway["mavlink"] = {**gateway["mavlink"], "auv_key_file": secrets.key_file("auv"),
                              "usv_key_file": secrets.key_file("usv")}

    def write(self) -> dict[str, Path]:
        self.out.mkdir(parents=True, exist_ok=True)
        plan_path = self.out / "plan.json"
        self.plan.write(plan_path)
        s, p = self.scenario, self.ports
        sensors = {k: getattr(s.sensors, k) for k in s.sensors.__dataclass_fields__}
        can = {"interface": self.can_interface, "channel": self.can_channel}
        auv = {
            "version": 1, "vehicle_id": self.vehicle_id, "system_id": 1,
            "mavlink_url": f"udpin:127.0.0.1:{p.mavlink_auv}",
            "origin": [s.frame.lat0, s.frame.lon0], "start": list(s.start),
            "start_heading_deg": s.start_heading_deg, "depth_m": s.auv_depth_m,
            "speed_mps": s.auv_speed_mps, "max_turn_rate_dps": AUV_MAX_TURN_RATE_DPS, "lookahead_m": 25.0,
            "seed": self.seed, "initial_position_sigma_m": s.initial_position_sigma_m,
            "initial_heading_sigma_deg": 0.0,
            # explicit links to every peer it hears from, rather than waiting for gossip to mesh
            # them (which, over TLS, does not always happen before the mission needs them)
            "zenoh": {"listen": [endpoint(p.zenoh_auv)],
                      "connect": [endpoint(p.zenoh_gateway), endpoint(p.zenoh_usv)]},
            "can": can, "sensors": sensors,
            "usbl": {"d_max_m": self.plan.d_max_m, "sound_speed": s.usbl.sound_speed,
                     "rel_sound_speed_error": s.usbl.rel_sound_speed_error,
                     "timing_error_s": s.usbl.timing_error_s, "rel_phase_error": s.usbl.rel_phase_error,
                     "random_to_constant": s.usbl.random_to_constant,
                     "angle_floor_rad": s.usbl.angle_floor_rad},
        }
        if self.devices == "real-protocols":
            auv["devices"] = {"dvl": "a50", "dvl_port": self.dvl_a50_port, "usbl": "s2c",
                              "usbl_port": self.usbl_s2c_port}
        usv = {
            "version": 1, "vehicle_id": self.usv_id, "system_id": 2,
            "mavlink_url": f"udpin:127.0.0.1:{p.mavlink_usv}",
            "origin": [s.frame.lat0, s.frame.lon0], "start": list(s.usv_start),
            "speed_mps": s.usv_speed_mps,
            "max_turn_rate_dps": max(math.degrees(s.usv_speed_mps / max(s.usv_turn_radius_m, 1.0)), 1.0),
            "lookahead_m": max(2.0 * s.usv_turn_radius_m, 10.0), "water_depth_m": s.water_depth_m,
            "beacon_slots": max(len(self.plan.beacons), 1),
            "zenoh": {"listen": [endpoint(p.zenoh_usv)], "connect": [endpoint(p.zenoh_gateway)]},
        }
        gateway = {
            "version": 1, "vehicle_id": self.vehicle_id, "usv_id": self.usv_id, "plan": "plan.json",
            "summary": "gateway_summary.json", "start_vehicles": self.start_vehicles,
            "start_at_s": self.start_at_s, "can": can,
            # the simulators' sensors count samples from the mission epoch; in lockstep arrival
            # times carry no information, free-running the gateway estimates the clock offset
            "sensor_time": {"sync": "mission" if self.lockstep else "estimate",
                            # in lockstep a sender may be a window (plus a published quantum) ahead of
                            # the mission time this process has heard of, and more while a progress
                            # report is on its way: arrival says little there, so the bound is loose
                            "max_skew_s": 30.0 if self.lockstep else 1.0,
                            # the DVL behind its driver (a process, TCP) comes later than the IMU on
                            # the bus: fused in time order, a driver's lag is not a late frame
                            "reorder_s": DRIVER_REORDER_S if self.devices == "real-protocols" else 0.0,
                            "rate_hz": {"IMU_RATE": s.sensors.imu_rate_hz, "IMU_ATTITUDE": s.sensors.imu_rate_hz,
                                        "DVL_VELOCITY": s.sensors.dvl_rate_hz,
                                        "DVL_STATUS": s.sensors.dvl_rate_hz, "DEPTH": 1.0}},
            "vehicle": {"cruise_speed_mps": s.auv_speed_mps, "max_turn_rate_dps": AUV_MAX_TURN_RATE_DPS,
                        "water_depth_m": s.water_depth_m},
            "zenoh": {"listen": [endpoint(p.zenoh_gateway)], "connect": []},
            "mavlink": {"auv_url": f"udpout:127.0.0.1:{p.mavlink_auv}",
                        "usv_url": f"udpout:127.0.0.1:{p.mavlink_usv}"},
            **self.gateway_extra,
        }
        paths = {"plan": plan_path, "auv": self.out / "sim_auv.toml", "usv": self.out / "sim_usv.toml",
                 "gateway": self.out / "gateway.toml"}
        if self.secure:
            self._make_secure(auv, usv, gateway)
        tables = [("auv", auv), ("usv", usv), ("gateway", gateway)]
        if self.devices == "real-protocols":  # the USBL driver publishes the pings as the AUV's identity
            zenoh = {"listen": [], "connect": [endpoint(p.zenoh_gateway)]}
            if self.secure:
                zenoh = self.secrets().secure_zenoh(zenoh, "sim_vehicle",
                                                    zenoh_publishers(self.vehicle_id, self.usv_id))
            paths["usbl_driver"] = self.out / "usbl_driver.toml"
            tables.append(("usbl_driver", {"version": 1, "usbl": {
                "host": "127.0.0.1", "port": self.usbl_s2c_port, "vehicle_id": self.vehicle_id,
                "backoff_max_s": 1.0}, "zenoh": zenoh}))
        for name, table in tables:
            paths[name].write_text(dumps_toml(table))
        return paths


class System:
    """Async context manager: sim_usv, sim_vehicle and (optionally) the gateway, running."""

    def __init__(self, config: SystemConfig, with_gateway: bool = True, t0: float | None = None) -> None:
        self.config = config
        self.with_gateway = with_gateway
        self.t0 = time.time() if t0 is None else t0
        self.processes: dict[str, ManagedProcess] = {}
        self.paths: dict[str, Path] = {}

    def _clock_args(self) -> list[str]:
        names = [n for n in PARTICIPANTS if n != "gateway" or self.with_gateway]
        lockstep = ["--lockstep", ",".join(names)] if self.config.lockstep else []
        return ["--t0", repr(self.t0), "--scale", repr(self.config.scale), *lockstep]

    async def __aenter__(self) -> System:
        self.paths = self.config.write()
        logs = self.config.out
        try:
            if self.with_gateway:
                self.processes["gateway"] = await spawn(
                    "gateway", ["-m", "gateway.cli", "gateway", "--config", str(self.paths["gateway"]),
                                *self._clock_args()], logs)
                await self.processes["gateway"].wait_ready()
            self.processes["sim_usv"] = await spawn(
                "sim_usv", ["-m", "sim_usv", "--config", str(self.paths["usv"]), *self._clock_args()], logs)
            if self.config.devices == "real-protocols":  # the driver first: sim_vehicle is ready once it connected
                self.processes["dvl_a50"] = await spawn("dvl_a50", self._driver_args(), logs)
                self.processes["usbl_evologics"] = await spawn(
                    "usbl_evologics", ["-m", "gateway.cli", "driver", "usbl-evologics", "--config",
                                       str(self.paths["usbl_driver"])], logs)
                for name in ("dvl_a50", "usbl_evologics"):
                    await self.processes[name].wait_ready()
            self.processes["sim_vehicle"] = await spawn(
                "sim_vehicle", ["-m", "sim_vehicle", "--config", str(self.paths["auv"]), *self._clock_args()],
                logs)
            for name in ("sim_usv", "sim_vehicle"):
                await self.processes[name].wait_ready()
        except BaseException:
            await self.stop()
            raise
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.stop()

    def _driver_args(self) -> list[str]:
        """``auvgw driver dvl-a50`` on the emulator: its counter counts the simulator's samples from t0."""
        c = self.config
        return ["-m", "gateway.cli", "driver", "dvl-a50", "--host", "127.0.0.1", "--port", str(c.dvl_a50_port),
                "--period-ms", repr(1000.0 / c.scenario.sensors.dvl_rate_hz), "--epoch", repr(self.t0),
                "--can-interface", c.can_interface, "--can-channel", c.can_channel]

    @property
    def drivers(self) -> list[str]:
        """The device drivers this run started (report.json names them)."""
        return ["dvl-a50", "usbl-evologics"] if self.config.devices == "real-protocols" else []

    async def stop(self) -> dict[str, int]:
        """SIGTERM the gateway first (it says goodbye to the vehicles), then the simulators."""
        codes: dict[str, int] = {}
        for name in ("gateway", "dvl_a50", "usbl_evologics", "sim_vehicle", "sim_usv"):
            if name in self.processes:
                codes[name] = await self.processes[name].stop()
        return codes

    def summary(self, name: str) -> dict[str, Any]:
        proc = self.processes.get(name)
        return {} if proc is None or proc.summary is None else proc.summary
