"""The ``workstation`` command: ``serve`` (the browser workstation), ``simulate``, ``sweep``, ``export``,
``report``, ``characterize``, ``calibrate`` and ``peers``."""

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
        "--allow-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="also accept the 3D page's websockets from this origin (scheme://host:port, e.g. the address other "
        "machines open with --host 0.0.0.0); repeatable. Default: only the workstation's own",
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
    srv.add_argument(
        "--anatomy",
        metavar="FILE",
        default=None,
        help="the lesion as a closed mesh (STL / PLY / OBJ, metres, world frame), or a JSON file with a "
        "scenario's lesion / pelvis / fixtures keys (docs/fixtures.md)",
    )
    srv.add_argument(
        "--world",
        metavar="FILE|realistic",
        default=None,
        help="simulate a world with the errors of a physical system (a world JSON file or the preset name)",
    )
    srv.add_argument(
        "--pivot-poses",
        type=int,
        default=8,
        metavar="N",
        help="with --world: pivot the shaft in the hole through N poses at docking and calibrate the tool "
        "(default 8; 0: none)",
    )
    srv.add_argument(
        "--plan",
        metavar="DIR",
        default=None,
        help="show this reach study (workstation sweep --out DIR): the lesion coloured by what the docked hole reaches",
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
    sim.add_argument(
        "--snake-model",
        metavar="MODEL.json",
        default=None,
        help="the controller's snake model (workstation calibrate; default: the scenario's or the shipped one)",
    )
    sim.add_argument(
        "--compare-feedback",
        action="store_true",
        help="in a world with a tip sensor, also run without its feedback into OUT/without_feedback (needs --out)",
    )
    swp = sub.add_parser(
        "sweep",
        help="run a study (reach planning or robustness) of many headless runs on Ray, locally or on a cluster",
    )
    swp.add_argument("study", help='study file (TOML: kind = "reach" or "robustness"; docs/studies.md)')
    swp.add_argument("--out", required=True, help="folder for results.parquet, summary.csv/.json and report.html")
    swp.add_argument(
        "--workers", type=int, default=None, help="worker processes of the local Ray (default: this machine's CPUs)"
    )
    swp.add_argument(
        "--address", default=None, help="join this Ray cluster (e.g. 10.0.0.5:6379 of `ray start --head`) instead"
    )
    swp.add_argument("--resume", action="store_true", help="continue the study in --out, skipping its finished cases")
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
    chz = sub.add_parser("characterize", help="record a characterization data set of a world's snake")
    chz.add_argument("--world", required=True, metavar="FILE|realistic", help="a world JSON file or the preset name")
    chz.add_argument("--out", required=True, help="CSV to write")
    chz.add_argument("--noise-m", type=float, default=1e-4, help="the tracker's noise, 1 σ per axis [m] (default 1e-4)")
    chz.add_argument("--points-per-mm", type=int, default=10, help="samples per mm of the motor's travel (default 10)")
    cal = sub.add_parser("calibrate", help="fit the snake model to characterization data")
    cal.add_argument(
        "data",
        help="characterization CSV (q_sdm_m, tip_x_m, tip_y_m, tip_z_m; with a direction column: the "
        "direction-dependent model)",
    )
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
            anatomy_file=args.anatomy,
            allow_origins=args.allow_origin,
            world=args.world,
            plan_dir=args.plan,
            pivot_poses=args.pivot_poses,
        )
    if args.command == "simulate":
        from workstation.headless import SEED_SCENARIO, main_simulate

        if args.record and args.out is None:
            print("error: --record needs --out (the folder for frames.csv and the recordings)", file=sys.stderr)
            return 2
        if args.compare_feedback and args.out is None:
            print(
                "error: --compare-feedback needs --out (the runs go to OUT and OUT/without_feedback)", file=sys.stderr
            )
            return 2
        return main_simulate(
            args.scenario or str(SEED_SCENARIO),
            args.out,
            args.allow_lag,
            record=args.record,
            snake_model=args.snake_model,
            compare_feedback=args.compare_feedback,
        )
    if args.command == "sweep":
        from workstation.studies import main_sweep

        return main_sweep(args.study, args.out, args.workers, args.address, args.resume)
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
    if args.command == "characterize":
        from workstation.headless.characterize import main_characterize

        return main_characterize(args.world, args.out, args.noise_m, args.points_per_mm)
    if args.command == "calibrate":
        import os

        # The fit is thousands of tiny least-squares solves: BLAS threads only contend for the CPUs
        # (on the 2-core VM under load, 585 samples took 173 s with them and 6 s without).
        if "numpy" not in sys.modules:
            os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
            os.environ.setdefault("OMP_NUM_THREADS", "1")
        from workstation.kinematics import calibrate_main

        return calibrate_main(args.data, args.out)
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":
    sys.exit(main())
