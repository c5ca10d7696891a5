"""docker/: no Docker engine runs here, so check what can be checked — the compose file's
`workstation` commands are valid invocations of this CLI, its ports stay on loopback, the image
binds loopback unless told, and it installs exactly as the README says."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from workstation.app.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())


def _workstation_commands() -> list[list[str]]:
    cmds = [svc["command"] for svc in COMPOSE["services"].values() if "command" in svc]
    return [c for c in cmds if c and c[0] == "workstation"]


def test_compose_runs_ursim_the_cable_peer_and_the_workstation() -> None:
    services = COMPOSE["services"]
    assert services["ursim"]["image"].startswith("universalrobots/ursim_")
    assert services["ursim"]["environment"]["ROBOT_MODEL"] == "UR5"
    assert [c[1] for c in _workstation_commands()] == ["peers", "serve"]


@pytest.mark.parametrize("command", _workstation_commands(), ids=lambda c: c[1])
def test_compose_commands_are_valid_cli_invocations(command: list[str]) -> None:
    args = build_parser().parse_args(command[1:])  # argparse exits (fails the test) on a bad option
    if args.command == "peers":
        from workstation.peers.cable_peer import build_parser as peer_parser

        peer_parser().parse_args(args.peer_args)
    if args.command == "serve" and args.hardware:
        assert (ROOT / args.hardware).is_file()


def test_published_ports_are_bound_to_loopback() -> None:
    for svc in COMPOSE["services"].values():
        for mapping in svc.get("ports", []):
            assert str(mapping).startswith("127.0.0.1:"), mapping


def test_the_image_installs_like_the_readme() -> None:
    readme = (ROOT / "README.md").read_text()
    run_cmd = re.search(r"```\n(python -m pip install -e \. && workstation serve)\n```", readme)
    assert run_cmd, "the README's run command moved"
    install = run_cmd.group(1).split(" && ")[0]
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    assert f"RUN {install}\n" in dockerfile
    assert re.search(r'^CMD \["workstation", "serve"', dockerfile, re.M)


def test_the_image_binds_loopback_unless_told_and_compose_tells_it() -> None:
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    cmd = re.search(r"^CMD (\[.*\])$", dockerfile, re.M)
    assert cmd is not None
    args = build_parser().parse_args(yaml.safe_load(cmd.group(1))[1:])
    assert (args.host, args.api_host) == ("127.0.0.1", "127.0.0.1")
    serve = next(c for c in _workstation_commands() if c[1] == "serve")
    told = build_parser().parse_args(serve[1:])
    assert (told.host, told.api_host) == ("0.0.0.0", "0.0.0.0")  # inside the container, behind loopback ports
    env = COMPOSE["services"]["workstation"]["environment"]
    assert env["WORKSTATION_TOKEN"] == "${WORKSTATION_TOKEN:-}"
