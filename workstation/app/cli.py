"""The ``workstation`` command: ``serve`` (the browser workstation), ``simulate``, ``export``, ``report``,
``calibrate`` and ``peers``."""

from __future__ import annotations

import argparse
import sys

from workstation.core import IDLE_POLL_AUTO_HZ, IDLE_POLL_CHOICES


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="workstation", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    srv = sub.add_parser("serve", help="run the browser workstation (simulated robot) until Ctrl-C")
    srv.add_argument("--host", default="127.0.0.1", help="address of the scene server (default 127.0.0.1)")
    srv.add_argument("--port", type=int, default=8080, help="port of the scene server (default 8080)")
    srv.add_argument("--rate", type=float, default=125.0, help="control loop rate [Hz] (125 CB3, 500 e-Series)")
    srv.add_argument("--api-host", default="127.0.0.1", help="address of the REST API (default 127.0.0.1)")
    srv.add_argument("--api-port", type=int, default=8000, help="port of the REST API (default 8000; 0 = off)")
    srv.add_argument(
        "--lease-timeout",
        type=float,
        default=5.0,
        help="a REST client holding control loses it after this long without a request [s] (default 5)",
    )
    srv.add_argument(
        "--hardware",
        metavar="CONFIG.toml",
        default=None,
        help="drive the real UR5 and cable motor (or their peers) with this config instead of the simulation",
    )
    srv.add_argument(
        "--loop-cpu",
        type=int,
        default=None,
        metavar="N",
        help="pin the control loop's process to CPU N (default: not pinned; with --idle-poll: the last CPU)",
    )
    srv.add_argument(
        "--idle-poll",
        choices=IDLE_POLL_CHOICES,
        default="auto",
        help="keep the loop's CPU from idling: virtual machines wake an idle CPU milliseconds late for the "
        "loop's timer; keeps that CPU 100 %% busy (default auto: on inside a VM at --rate "
        f"{IDLE_POLL_AUTO_HZ:g} Hz or more, off at the default 125 Hz)",
    )
    sim = sub.add_parser("simulate", help="run a scenario headless against the simulated plant snake")
    sim.add_argument(
        "scenario",
        nargs="?",
        default=None,
        help="scenario JSON (default: the seed lesion)",
    )
    sim.add_argument("--out", default=None, help="write frames.csv and summary.json into this folder")
    sim.add_argument(
        "--record",
        action="store_true",
        help="also write telemetry.mcap and scene.viser next to frames.csv (needs --out)",
    )
    sim.add_argument(
        "--allow-lag",
        action="store_true",
        help="run even where the pre-motion dry run predicts the robot cannot follow the path",
    )
    peers = sub.add_parser(
        "peers",
        help="protocol-level stand-ins for the UR controller and the cable drive (tests and demos without hardware)",
    )
    peers.add_argument("which", choices=["ur", "cable"], help="which peer to run")
    peers.add_argument("peer_args", nargs=argparse.REMAINDER, help="the peer's own options (see `peers ur --help`)")
    exp = sub.add_parser("export", help="export a recording: frames.csv columns (MCAP) or a replay HTML (.viser)")
    exp.add_argument("run", help="a telemetry .mcap, a .viser scene recording, or a recording/simulate folder")
    exp.add_argument("--csv", default=None, help="write the frames.csv columns of the MCAP here")
    exp.add_argument("--html", default=None, help="write a self-contained replay HTML of the .viser here")
    rep = sub.add_parser("report", help="figures (PNG) and a one-page HTML summary of a run")
    rep.add_argument("run", help="a simulate output folder (frames.csv, summary.json) or a telemetry .mcap")
    rep.add_argument("--out", required=True, help="folder for the PNGs and report.html")
    cal = sub.add_parser("calibrate", help="fit the snake model to characterization data")
    cal.add_argument("data", help="characterization CSV (q_sdm_m, l_hat, tip_x_m, tip_y_m, tip_z_m)")
    cal.add_argument("--out", required=True, help="model JSON to write")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _dispatch(args)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # a bug: still one line for the user, the details for the report
        print(f"error: internal error ({type(exc).__name__}: {exc}); please report it", file=sys.stderr)
        return 1


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "serve":
        from workstation.app.serve import main_serve

        api_port = args.api_port if args.api_port > 0 else None
        return main_serve(
            args.host,
            args.port,
            args.rate,
            args.api_host,
            api_port,
            args.lease_timeout,
            args.hardware,
            loop_cpu=args.loop_cpu,
            idle_poll=args.idle_poll,
        )
    if args.command == "simulate":
        from workstation.headless import SEED_SCENARIO, main_simulate

        if args.record and args.out is None:
            print("error: --record needs --out (the folder for frames.csv and the recordings)", file=sys.stderr)
            return 2
        return main_simulate(args.scenario or str(SEED_SCENARIO), args.out, args.allow_lag, record=args.record)
    if args.command == "export":
        from workstation.recording.cli import main_export

        return main_export(args.run, args.csv, args.html)
    if args.command == "report":
        from workstation.recording.cli import main_report

        return main_report(args.run, args.out)
    if args.command == "peers":
        if args.which == "ur":
            from workstation.peers.ur_peer import main as ur_peer_main

            return ur_peer_main(list(args.peer_args))
        from workstation.peers.cable_peer import main as cable_peer_main

        return cable_peer_main(list(args.peer_args))
    if args.command == "calibrate":
        from workstation.kinematics import calibrate_main

        return calibrate_main(args.data, args.out)
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":
    sys.exit(main())
