"""Keys, certificates and Zenoh security in the configuration files, and what the launcher makes of them.

A bad key file or security table is a settings error naming the field, exit
2, through each process's command line (a link must never come up unsigned
or in the clear because its file was wrong). The launcher's secure run: files
readable by their owner only, the same key on both ends of each MAVLink link,
nothing secret in any TOML, and no multicast scouting anywhere.
"""

from __future__ import annotations

import copy
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from gateway.cli import main as auvgw
from gateway.config import load_config, mavlink_codec
from gateway.launcher import SystemConfig, zenoh_publishers
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from links.security import CertificateAuthority, new_signing_key, write_secret
from links.zenoh_port import ZenohConfig
from protocols.settings import Reader, SettingsError, dumps_toml
from sim_usv.__main__ import UsvSimConfig
from sim_usv.__main__ import main as sim_usv
from sim_vehicle.__main__ import AuvSimConfig
from sim_vehicle.__main__ import main as sim_vehicle

GOOD_KEY = "0123456789abcdef" * 4 + "\n"
GATEWAY: dict[str, Any] = {"version": 1, "vehicle_id": "auv1", "plan": "plan.json",
                           "can": {"interface": "virtual", "channel": "x"}, "zenoh": {},
                           "mavlink": {"auv_url": "udpout:127.0.0.1:14550"}}
SIM_AUV: dict[str, Any] = {"version": 1, "mavlink_url": "udpin:127.0.0.1:14550", "origin": [43.2, 5.3],
                           "depth_m": 30.0, "usbl": {"d_max_m": 120.0}}
SIM_USV: dict[str, Any] = {"version": 1, "mavlink_url": "udpin:127.0.0.1:14560", "origin": [43.2, 5.3],
                           "water_depth_m": 60.0}
RUNNERS: dict[str, Callable[[Path], int]] = {
    "gateway": lambda p: auvgw(["gateway", "--config", str(p)]),
    "sim_vehicle": lambda p: sim_vehicle(["--config", str(p), "--t0", "0"]),
    "sim_usv": lambda p: sim_usv(["--config", str(p), "--t0", "0"]),
}


def one_line_naming(run: Callable[[Path], int], path: Path, field: str, capsys: pytest.CaptureFixture[str]) -> str:
    assert run(path) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"'{field}'" in err, err
    return err


@pytest.mark.parametrize("text, problem", [
    ("0123456789abcdef" * 3 + "\n", "48 characters"), ("0123456789abcdeg" * 4, "'g' at position 16"),
    ("00" * 32, "all zeros"), (None, "cannot be read"),
])
@pytest.mark.parametrize("reader, field", [("gateway", "mavlink.auv_key_file"), ("gateway", "mavlink.usv_key_file"),
                                           ("sim_vehicle", "key_file"), ("sim_usv", "key_file")])
def test_a_bad_key_file_is_one_line_naming_the_field(reader: str, field: str, text: str | None, problem: str,
                                                     tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    if text is not None:
        write_secret(tmp_path / "vehicle.key", text)
    data = copy.deepcopy({"gateway": GATEWAY, "sim_vehicle": SIM_AUV, "sim_usv": SIM_USV}[reader])
    table = data["mavlink"] if reader == "gateway" else data
    table[field.rsplit(".", 1)[-1]] = "vehicle.key"  # relative: to the configuration file's folder
    (tmp_path / "config.toml").write_text(dumps_toml(data))
    err = one_line_naming(RUNNERS[reader], tmp_path / "config.toml", field, capsys)
    assert problem in err
    if text is not None:
        assert text.strip() not in err  # not even a wrong key is echoed


def test_a_good_key_file_signs_the_link_and_none_leaves_it_unsigned(tmp_path: Path) -> None:
    write_secret(tmp_path / "auv.key", GOOD_KEY)
    data = copy.deepcopy(GATEWAY)
    data["mavlink"]["auv_key_file"] = "auv.key"
    (tmp_path / "gateway.toml").write_text(dumps_toml(data))
    config = load_config(tmp_path / "gateway.toml")
    assert config.auv_signing is not None and config.auv_signing.key == bytes.fromhex(GOOD_KEY.strip())
    assert config.usv_signing is None and not config.signing
    assert mavlink_codec(config, "auv").signing == config.auv_signing
    assert mavlink_codec(config, "usv").signing is None  # today's behaviour where no key is given


@pytest.fixture(scope="module")
def secure_run(tmp_path_factory: pytest.TempPathFactory) -> SystemConfig:
    scenario = load_scenario("quick")
    config = SystemConfig(tmp_path_factory.mktemp("run"), scenario, make_plan(scenario, seed=0), 40.0, 3,
                          secure=True)
    config.write()
    return config


def test_the_launcher_makes_every_secret_owner_only(secure_run: SystemConfig) -> None:
    folder = secure_run.secrets().folder
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    secret = [p for p in folder.iterdir() if p.suffix in (".key", ".password") or p.name == "zenoh_users.txt"]
    assert len(secret) == 2 + 4 + 4 + 1  # two MAVLink keys, four TLS keys and passwords, the dictionary
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in secret), [oct(p.stat().st_mode) for p in secret]


def test_the_launchers_files_read_back_signed_and_secure(secure_run: SystemConfig) -> None:
    out = secure_run.out
    gateway = load_config(out / "gateway.toml")
    auv, usv = AuvSimConfig.read(out / "sim_auv.toml"), UsvSimConfig.read(out / "sim_usv.toml")
    assert gateway.auv_signing is not None and gateway.usv_signing is not None and secure_run.signing
    assert auv.signing is not None and usv.signing is not None
    assert gateway.auv_signing.key == auv.signing.key and gateway.usv_signing.key == usv.signing.key
    assert auv.signing.key != usv.signing.key  # a key per vehicle
    zenohs = {"gateway": gateway.zenoh, "sim_vehicle": auv.zenoh, "sim_usv": usv.zenoh,
              "observer": secure_run.observer_zenoh()}
    for user, z in zenohs.items():
        assert z.secure and z.auth is not None and z.auth.user == user
        settings = z.settings()
        assert settings["scouting/multicast/enabled"] is False and settings["mode"] == "peer"
        assert all(e.startswith("tls/127.0.0.1:") for e in (*z.listen, *z.connect))
        assert settings["access_control"]["default_permission"] == "deny"
        assert z.auth.password not in repr(z)


def test_no_secret_is_written_into_a_configuration_file(secure_run: SystemConfig) -> None:
    folder = secure_run.secrets().folder
    secrets = [p.read_text().strip() for p in folder.iterdir() if p.suffix in (".key", ".password")]
    for toml in secure_run.out.glob("*.toml"):
        text = toml.read_text()
        assert not any(s in text for s in secrets), toml


def test_the_default_run_stays_in_the_clear(tmp_path: Path) -> None:
    """What the MAVSDK interop tests use: no keys, plain TCP, nothing made."""
    scenario = load_scenario("quick")
    config = SystemConfig(tmp_path, scenario, make_plan(scenario, seed=0), 40.0, 3)
    config.write()
    gateway = load_config(tmp_path / "gateway.toml")
    assert gateway.auv_signing is None and gateway.usv_signing is None and gateway.zenoh.tls is None
    assert not (tmp_path / "secrets").exists() and not config.observer_zenoh().secure


# -- [zenoh] security tables --------------------------------------------------------------------------

@pytest.fixture
def zenoh_table(secure_run: SystemConfig) -> dict[str, Any]:
    plain = {"listen": ["tcp/127.0.0.1:7447"], "connect": []}
    table = secure_run.secrets().secure_zenoh(plain, "gateway", zenoh_publishers("auv1", "usv1"))
    # absolute paths: these tables are read from a tmp folder of their own
    for name in ("tls", "auth"):
        table[name] = {k: str(secure_run.out / v) if k.endswith(("_file", "certificate", "_key")) else v
                       for k, v in table[name].items()}
    return table


def rogue_certificate(tmp: Path) -> str:
    return str(CertificateAuthority(tmp / "other").issue("x").certificate)


ZENOH_CASES: list[tuple[str, Callable[[dict[str, Any], Path], None], str, str]] = [
    ("tls endpoint without tls", lambda t, _: t.pop("tls"), "zenoh.listen", "no [zenoh.tls]"),
    ("tcp endpoint beside tls", lambda t, _: t.update(connect=["tcp/127.0.0.1:1"]), "zenoh.connect", "not TLS"),
    ("listener without its certificate", lambda t, _: t["tls"].update(certificate="", mutual=False),
     "zenoh.tls.certificate", "is missing"),
    ("a key without its certificate", lambda t, _: t["tls"].pop("certificate"), "zenoh.tls.certificate",
     "goes with its private key"),
    ("unreadable CA", lambda t, p: t["tls"].update(root_ca_certificate=str(p / "none.pem")),
     "zenoh.tls.root_ca_certificate", "cannot be read"),
    ("unknown tls field", lambda t, _: t["tls"].update(verify=False), "zenoh.tls.verify", "unknown"),
    ("listener without dictionary", lambda t, _: t["auth"].pop("dictionary_file"), "zenoh.auth.dictionary_file",
     "is missing"),
    ("a bad dictionary", lambda t, p: t["auth"].update(dictionary_file=str(write_secret(p / "d", "alice\n"))),
     "zenoh.auth.dictionary_file", "not 'user:password'"),
    ("an empty password", lambda t, p: t["auth"].update(password_file=str(write_secret(p / "pw", "\n"))),
     "zenoh.auth.password_file", "one non-empty line"),
    ("a user with a colon", lambda t, _: t["auth"].update(user="a:b"), "zenoh.auth.user", "without ':'"),
    ("access with no names to match", lambda t, _: (t.pop("auth"), t["tls"].update(mutual=False)), "zenoh.access",
     "needs [zenoh.auth] or mutual TLS"),
    ("a publisher nobody knows", lambda t, _: t["access"]["publishers"].update({"auv/auv1/usbl/ping": ["mallory"]}),
     "zenoh.access.publishers.auv/auv1/usbl/ping", "'mallory'"),
    ("a bad key expression", lambda t, _: t["access"]["publishers"].update({"a//b": ["gateway"]}),
     "zenoh.access.publishers.a//b", "not a valid Zenoh key expression"),
    ("no users", lambda t, _: t["access"].update(users=[]), "zenoh.access.users", "is empty"),
]


@pytest.mark.parametrize("case, mutate, field, problem", ZENOH_CASES, ids=[c[0] for c in ZENOH_CASES])
def test_a_bad_zenoh_security_table_is_one_line_naming_the_field(
        case: str, mutate: Callable[[dict[str, Any], Path], None], field: str, problem: str,
        zenoh_table: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mutate(zenoh_table, tmp_path)
    (tmp_path / "gateway.toml").write_text(dumps_toml({**GATEWAY, "zenoh": zenoh_table}))
    err = one_line_naming(RUNNERS["gateway"], tmp_path / "gateway.toml", field, capsys)
    assert problem in err


def test_the_good_table_reads_into_zenohs_own_settings(zenoh_table: dict[str, Any]) -> None:
    config = ZenohConfig.read(Reader(zenoh_table, "t", "zenoh"), Path("/"))
    s = config.settings()
    assert s["listen/endpoints"] == ["tls/127.0.0.1:7447"]
    assert s["transport/link/tls/enable_mtls"] is True
    assert s["transport/link/tls/listen_certificate"] == s["transport/link/tls/connect_certificate"]
    assert s["transport/auth/usrpwd/user"] == "gateway" and "transport/auth/usrpwd/dictionary_file" in s
    acl = s["access_control"]
    ping_rules = [r for r in acl["rules"] if r["key_exprs"] == ["auv/auv1/usbl/ping"]]
    assert [r["permission"] for r in ping_rules] == ["deny"]
    (policy,) = [p for p in acl["policies"] if p["rules"] == [ping_rules[0]["id"]]]
    # everyone but the driver, named both ways
    assert sorted(policy["subjects"]) == sorted(f"{u} by {k}" for u in ("gateway", "sim_usv", "observer")
                                                for k in ("user", "certificate"))
    config.to_zenoh()  # Zenoh itself takes every key


def test_a_reader_error_is_a_settings_error() -> None:
    with pytest.raises(SettingsError, match=r"'zenoh\.listen'"):
        ZenohConfig.read(Reader({"listen": ["tls/127.0.0.1:1"]}, "t", "zenoh"))


def test_a_fresh_key_reads_back() -> None:
    from protocols.mavlink_codec import parse_signing_key
    assert len(parse_signing_key(new_signing_key())) == 32


# -- the README's "Security" examples ------------------------------------------------------------

def _readme_security() -> str:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    return readme.split("## Security\n", 1)[1].split("\n## ", 1)[0]


def test_the_readmes_gateway_security_example_reads(tmp_path: Path) -> None:
    (block,) = [b.split("```", 1)[0] for b in _readme_security().split("```toml\n")[1:] if "auv_key_file" in b]
    for name in ("auv", "usv"):
        write_secret(tmp_path / "keys" / f"{name}.key", new_signing_key())
    tls = tmp_path / "tls"
    CertificateAuthority(tls).issue("gateway", hosts=("10.0.0.1",))
    write_secret(tls / "gateway.password", "pw\n")
    write_secret(tls / "zenoh_users.txt", "usbl_driver:a\nusv:b\n")
    path = tmp_path / "gateway.toml"
    path.write_text('version = 1\nvehicle_id = "auv1"\nplan = "plan.json"\n' + block)
    config = load_config(path)
    assert config.signing and config.zenoh.secure
    access = config.zenoh.access
    assert access is not None and ("auv/auv1/usbl/ping", ("usbl_driver",)) in access.publishers


def test_the_readmes_router_example_is_a_zenoh_configuration() -> None:
    import zenoh
    (block,) = [b.split("```", 1)[0] for b in _readme_security().split("```json5\n")[1:]]
    zenoh.Config.from_json5(block)  # Zenoh's own parser: every key spelled as this version reads it
