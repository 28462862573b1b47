"""docker-compose.yml, Dockerfile, .dockerignore and .env.example checked statically (there is
no Docker engine here): every command parses with the real CLI, files and ports match."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import yaml

from api.cli import build_parser
from api.config import Settings

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _parse(cmd: list[str]):
    assert cmd[0] == "swarmplan", cmd
    try:
        return build_parser().parse_args(cmd[1:])
    except SystemExit as err:  # argparse refuses an unknown flag or value
        raise AssertionError(f"{shlex.join(cmd)} does not parse with the swarmplan CLI") from err


def _udp_port(url: str) -> int:
    m = re.fullmatch(r"udpin://[^:]+:(\d+)", url)
    assert m, url
    return int(m.group(1))


def test_services_and_build(compose):
    services = compose["services"]
    assert {"api", "emulator"} <= set(services)
    for name in ("api", "emulator"):
        b = services[name]["build"]
        assert (ROOT / b["context"]).is_dir()
        assert (ROOT / b["context"] / b["dockerfile"]).is_file()
    sitl = [s for s in services.values() if s.get("profiles")]
    assert sitl and all("sitl" in s["profiles"] for s in sitl)


def test_sitl_sends_to_the_api(compose):
    import ipaddress

    services = compose["services"]
    api_ip = services["api"]["networks"]["mavlink"]["ipv4_address"]
    subnet = ipaddress.ip_network(compose["networks"]["mavlink"]["ipam"]["config"][0]["subnet"])
    assert ipaddress.ip_address(api_ip) in subnet
    sitl = services["px4-sitl"]
    assert sitl["command"] == [api_ip]
    for name in ("emulator", "px4-sitl"):
        assert "mavlink" in services[name]["networks"]


def test_commands_parse_and_ports_match(compose):
    api, emu = compose["services"]["api"], compose["services"]["emulator"]
    a = _parse(api["command"])
    assert a.command == "serve"
    http = [p.split(":") for p in api["ports"]]
    assert [int(c) for _, c in http] == [a.port]
    gcs_port = _udp_port(a.mavlink_url)
    assert f"{gcs_port}/udp" in api["expose"]
    e = _parse(emu["command"])
    assert e.command == "emulate"
    args = vars(e)
    assert args["gcs_host"] == "api" and int(args["gcs_port"]) == gcs_port
    base, n = int(args["base_port"]), int(args["vehicles"])
    assert f"{base}-{base + n - 1}/udp" in emu["expose"]
    home = args["home"]
    lat, lon = (float(x) for x in (home.split(",") if isinstance(home, str) else home))
    env = api["environment"]
    assert (float(env["SWARMPLAN_HOME_LAT"]), float(env["SWARMPLAN_HOME_LON"])) == (lat, lon)
    assert "8000" in " ".join(api["healthcheck"]["test"]) and str(a.port) == "8000"


def test_database_on_a_volume(compose):
    api = compose["services"]["api"]
    url = api["environment"]["SWARMPLAN_DATABASE_URL"]
    assert url.startswith("sqlite:////")
    db_path = url[len("sqlite:///") :]
    mounts = [v.split(":") for v in api["volumes"]]
    assert any(
        db_path.startswith(target.rstrip("/") + "/") and vol in compose["volumes"]
        for vol, target in mounts
    )


def test_environment_names_are_settings(compose):
    fields = {f"SWARMPLAN_{k.upper()}" for k in Settings.model_fields}
    for svc in compose["services"].values():
        for k in svc.get("environment", {}):
            if k.startswith("SWARMPLAN_"):
                assert k in fields, k
    keys = [
        line.split("=", 1)[0].lstrip("# ").strip()
        for line in (ROOT / ".env.example").read_text().splitlines()
        if re.match(r"^#?\s?SWARMPLAN_[A-Z_]+=", line)
    ]
    assert keys and set(keys) <= fields, set(keys) - fields
    assert fields - {"SWARMPLAN_API_KEYS"} <= set(keys) | {"SWARMPLAN_API_KEYS"}, fields - set(keys)
    Settings(_env_file=str(ROOT / ".env.example"))  # the example itself is valid


def test_dockerfile():
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim\b", text, re.M)
    assert "-c constraints.txt" in text
    assert "--extra-index-url https://download.pytorch.org/whl/cpu" in text
    assert re.search(r"^torch==2\.13\.0$", (ROOT / "constraints.txt").read_text(), re.M)
    for m in re.finditer(r"^COPY\s+(.+?)\s+\S+$", text, re.M):
        for src in m.group(1).split():
            assert (ROOT / src).exists(), src
    cmd = re.search(r"^CMD\s+(\[.*\])$", text, re.M)
    assert cmd
    args = _parse(yaml.safe_load(cmd.group(1)))
    assert args.command == "serve"
    exposed = re.search(r"^EXPOSE\s+(.+)$", text, re.M).group(1).split()
    assert str(args.port) in exposed and "14550/udp" in exposed


def test_dockerignore():
    lines = {x.strip() for x in (ROOT / ".dockerignore").read_text().splitlines()}
    assert {".git", ".venv", "*.db"} <= lines
