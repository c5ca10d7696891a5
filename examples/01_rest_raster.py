"""Raster the lesion surface through the REST API: take control, dock, enable, run, release.

Against a running ``workstation serve`` (API on http://127.0.0.1:8000 by default):

    WORKSTATION_TOKEN=... python examples/01_rest_raster.py [--url URL] [--speed 0.005]

The raster is built from the anatomy: parallel lines across the lesion-boundary path's patch
(in the plane of its two principal directions), each point projected onto the lesion
ellipsoid (``Anatomy.project_to_lesion``), run back and forth (boustrophedon). Progress comes
from ``GET /api/v1/paths/{id}`` until the path is done; the lease's ``lease_id`` goes with every
command (``X-Lease-Id``), a heartbeat every 0.2 s keeps the deadman alive while motion is enabled
(reads do not count), and the lease is released at the end (also on Ctrl-C or an error).
Units: metres, m/s.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from workstation.api import load_or_create_token  # noqa: E402
from workstation.core import DEFAULT_ANATOMY, Anatomy  # noqa: E402


def raster_over_lesion(
    anatomy: Anatomy = DEFAULT_ANATOMY, lines: int = 7, points_per_line: int = 12, shrink: float = 0.7
) -> np.ndarray:
    """Boustrophedon raster on the lesion surface [m], world frame. Shape (lines · points_per_line, 3).

    The lines run along the boundary patch's first principal direction, spaced along the
    second, over ``shrink`` × the patch's extent around its centroid.
    """
    boundary = anatomy.lesion_boundary_path()
    center = boundary.mean(axis=0)
    _, _, vt = np.linalg.svd(boundary - center)
    e1, e2 = vt[0], vt[1]
    a = (boundary - center) @ e1
    b = (boundary - center) @ e2
    a_lo, a_hi = shrink * a.min(), shrink * a.max()
    rows = []
    for k, bk in enumerate(np.linspace(shrink * b.min(), shrink * b.max(), lines)):
        sa = np.linspace(a_lo, a_hi, points_per_line)
        if k % 2:
            sa = sa[::-1]
        rows.append(center + np.outer(sa, e1) + bk * e2)
    return anatomy.project_to_lesion(np.vstack(rows))


class Client:
    """Minimal JSON client for ``/api/v1`` (standard library only)."""

    def __init__(self, url: str, token: str, client_id: str = "raster-example") -> None:
        self.base = url.rstrip("/") + "/api/v1"
        self.headers = {"Authorization": f"Bearer {token}", "X-Client-Id": client_id}

    def take(self) -> str:
        """Take the lease; its ``lease_id`` goes with every later call. Returns the holder's name."""
        out = self("POST", "/control")
        self.headers["X-Lease-Id"] = out["lease_id"]
        return str(out["holder"])

    def heartbeats(self, every_s: float = 0.2) -> threading.Event:
        """Send ``POST /control/heartbeat`` every ``every_s`` from a thread until the returned event is set."""
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(every_s):
                self("POST", "/control/heartbeat")

        threading.Thread(target=beat, name="heartbeat", daemon=True).start()
        return stop

    def __call__(self, method: str, path: str, body: Any = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(
            self.base + path, data=data, method=method, headers={**self.headers, "Content-Type": "application/json"}
        )
        try:
            with urllib.request.urlopen(req, timeout=60) as resp:
                return json.loads(resp.read())
        except urllib.error.HTTPError as exc:
            raise SystemExit(f"{method} {path}: HTTP {exc.code}: {exc.read().decode()}") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default=os.environ.get("WORKSTATION_URL", "http://127.0.0.1:8000"))
    p.add_argument("--speed", type=float, default=0.005, help="tip speed along the raster [m/s]")
    p.add_argument("--hole", default="hole_1", help="screw hole to dock into (GET /api/v1/entries)")
    args = p.parse_args(argv)
    api = Client(args.url, load_or_create_token().token)
    points = raster_over_lesion()
    print(f"raster: {len(points)} points on the lesion surface")
    print("control:", api.take())
    beating = api.heartbeats()
    try:
        api("POST", "/disable")
        entry = api("PUT", "/entry", {"name": args.hole})
        print(f"docked in {entry['name']} (RCM at {[round(v, 4) for v in entry['point_m']]} m)")
        api("POST", "/enable")
        path = api("POST", "/paths", {"points_m": points.tolist(), "speed_m_s": args.speed})
        print(f"path {path['id']}: {path['length_m'] * 1000:.1f} mm at {path['speed_m_s'] * 1000:.1f} mm/s")
        worst_rcm = 0.0
        while True:
            st = api("GET", f"/paths/{path['id']}")
            s = api("GET", "/state")
            worst_rcm = max(worst_rcm, s["rcm_distance_m"])
            print(
                f"  {st['state']:<11} segment {st['index']:3d}  {100 * st['fraction']:5.1f} %  "
                f"tip error {s['tip_error_m'] * 1000:.3f} mm  RCM {s['rcm_distance_m'] * 1000:.3f} mm",
                flush=True,
            )
            if st["state"] in ("done", "stopped"):
                break
            time.sleep(0.5)
        print(f"{st['state']}; largest RCM distance seen {worst_rcm * 1000:.3f} mm (ε {s['eps_m'] * 1000:.2f} mm)")
    finally:
        beating.set()
        api("DELETE", "/control")
        print("control released")
    return 0 if st["state"] == "done" else 1


if __name__ == "__main__":
    sys.exit(main())
