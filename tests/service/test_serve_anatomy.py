"""``workstation serve --anatomy FILE``: the lesion mesh and fixtures reach the control process, the
scene draws that mesh, and an unusable file stops serve with one line before anything starts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import trimesh

from tests.support.net import free_port

ROOT = Path(__file__).resolve().parents[2]
LESION = ROOT / "assets" / "lesions" / "irregular_lesion.stl"


def _serve(args: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "workstation", "serve", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def test_an_unusable_anatomy_file_stops_serve_in_one_line(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    open_mesh = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    bad = tmp_path / "open.stl"
    open_mesh.export(bad)
    r = subprocess.run(
        [sys.executable, "-m", "workstation", "serve", "--anatomy", str(bad), "--port", str(free_port())],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "error: --anatomy: " in r.stderr and "not watertight" in r.stderr


def test_serve_runs_the_lesion_mesh_and_its_fixtures(tmp_path: Path) -> None:
    """An anatomy JSON with the shipped irregular lesion and a plane: the API's state and fixtures are
    the mesh's (the docked tip's distance from it) and the plane."""
    anatomy = tmp_path / "anatomy.json"
    anatomy.write_text(
        json.dumps(
            {"lesion": {"mesh": str(LESION)}, "fixtures": {"planes": [{"point_m": [0, 0, -1], "normal": [0, 0, 1]}]}}
        )
    )
    port, api_port = free_port(), free_port()
    env = {k: v for k, v in os.environ.items() if k != "WORKSTATION_TOKEN"}
    env["WORKSTATION_TOKEN"] = token = "anatomy-test-token-0123456789"
    proc = _serve(["--anatomy", str(anatomy), "--port", str(port), "--api-port", str(api_port)], env)
    try:
        assert proc.stdout is not None
        lines = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and "REST API:" not in (lines[-1] if lines else ""):
            lines.append(proc.stdout.readline())
        assert "REST API:" in lines[-1], "".join(lines)

        def get(path: str) -> dict:
            req = urllib.request.Request(
                f"http://127.0.0.1:{api_port}/api/v1{path}", headers={"Authorization": f"Bearer {token}"}
            )
            with urllib.request.urlopen(req, timeout=10) as resp:
                return json.loads(resp.read())

        from workstation.headless.anatomy_files import load_mesh

        lesion = load_mesh(LESION)
        state = get("/state")
        assert state["fixtures"] == "planes[0]"
        assert abs(state["tip_outside_lesion_m"] - float(lesion.signed_distance(state["tip_m"])[0])) < 1e-9
        fx = get("/fixtures")
        assert fx["planes"][0]["normal"] == [0.0, 0.0, 1.0] and fx["tip_in_lesion"] is None
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
