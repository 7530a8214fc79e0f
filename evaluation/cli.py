"""The `acoustic-slam` command line: parses, calls one library function, prints."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import NoReturn
from collections.abc import Sequence
from pathlib import Path

from frontend.errors import AcousticSlamError

DEFAULT_START = (1.5, 1.5, 5.0)
NOT_BUILT = {
    "record": "dataset recording (SOFA)",
    "evaluate": "offline evaluation of a recorded dataset",
    "reproduce": "the thesis tables side by side",
    "sweep": "Dask sweeps",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit status 2
        print(f"acoustic-slam: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _floats(count: int):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers, got {text!r}") from None
        if len(values) != count:
            raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers, got {text!r}")
        return values

    return parse


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults shown in --help, except where there is none."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        return action.help if action.default is None else super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="acoustic-slam", description="A robot that maps a room by listening to its own echoes.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    explore = commands.add_parser(
        "explore", help="online simulated exploration (no flags: the thesis scenario)",
        formatter_class=_Help,
    )
    explore.add_argument("--room", type=_floats(3), default=(10.0, 10.0, 10.0), metavar="L,W,H", help="shoebox room size (m)")
    explore.add_argument("--start", type=_floats(3), default=DEFAULT_START, metavar="X,Y,Z",
                         help="start of the array's base centre (m, from a room corner)")
    explore.add_argument("--heading", type=float, default=0.0, metavar="DEG", help="start heading from +x (degrees)")
    explore.add_argument("--steps", type=int, default=1000, help="measure-and-move steps")
    explore.add_argument("--excitation", choices=("mls", "ideal"), default="mls",
                         help="played signal: a maximum length sequence, or the ideal impulse (true RIRs)")
    explore.add_argument("--mls-order", type=int, default=15, help="MLS order m: 2^m - 1 samples a period")
    explore.add_argument("--snr-db", type=float, default=None, help="recording SNR (dB) (default: noiseless)")
    explore.add_argument("--odometry-noise", type=_floats(2), default=(0.0, 0.0), metavar="T,R",
                         help="odometry error per metre driven: T translation std (fraction), R heading std (degrees)")
    explore.add_argument("--frontend", choices=("thesis", "default"), default="default",
                         help="the thesis's echo processing, or this project's")
    explore.add_argument("--backend", choices=("factor-graph", "ekf", "dead-reckoning", "all"), default="all",
                         help="which backends run (the first steers the planner)")
    explore.add_argument("--seed", type=int, default=0, help="random seed: a run is reproducible bit for bit")
    explore.add_argument("--out", type=Path, default=None, help="output directory (default: runs/<timestamp>)")
    for name, what in NOT_BUILT.items():
        commands.add_parser(name, help=f"{what} [not built yet]")
    return parser


def _explore(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from evaluation.explore import Scenario, default_out_dir, explore

    scenario = Scenario(
        room=args.room, start=args.start, heading_deg=args.heading, steps=args.steps, excitation=args.excitation,
        mls_order=args.mls_order, snr_db=args.snr_db, odometry_noise=args.odometry_noise, frontend=args.frontend,
        backend=args.backend, seed=args.seed,
    )
    out = args.out or default_out_dir()
    bars: list[tqdm] = []  # the bar appears with the first step done, so bad input shows no bar

    def progress(step: int) -> None:
        if not bars:
            bars.append(tqdm(total=scenario.steps, desc="exploring", unit="step", file=sys.stderr))
        bars[0].update(1)

    try:
        report = explore(scenario, out, progress=progress)
    except AcousticSlamError as exc:
        if "outside the room" in str(exc) and args.start == DEFAULT_START:
            default = ",".join(f"{v:g}" for v in DEFAULT_START)
            raise AcousticSlamError(f"{exc}; --start defaults to {default}: give one inside the room") from None
        raise
    finally:
        for bar in bars:
            bar.close()
    print(_table(report))
    print(f"wrote {out / 'report.json'}")
    return 0


def _table(report: dict) -> str:
    rows = [("backend", "map RMS m", "ATE m", "wall offset m", "wall angle deg", "walls found", "false walls")]
    for name, scores in report["backends"].items():
        def fmt(value, digits=4):
            return "-" if value is None else f"{value:.{digits}f}"
        rows.append((name, fmt(scores["map_rms_m"]), fmt(scores["ate_rmse_m"]), fmt(scores["wall_offset_rmse_m"]),
                     fmt(scores["wall_angle_rmse_deg"], 3), str(scores["walls_found"]), str(scores["false_walls"])))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)) for row in rows]
    planner = report["planner"]
    lines.append(f"planner: collisions {planner['collisions']}, min clearance {planner['min_clearance_m']:.2f} m, "
                 f"perimeter coverage {planner['perimeter_coverage']:.2f}")
    stages = ", ".join(f"{stage} {report['timing_ms'][stage]['median']:.1f}" for stage in ("simulate", "frontend", "backend", "planner"))
    lines.append(f"time: {report['wall_time_s']:.1f} s; per step, median ms: {stages}")
    return "\n".join(lines)


class _Terminated(BaseException):
    """SIGTERM, raised where the program is so that its clean-up runs as for Ctrl-C."""


def _on_sigterm(number: int, frame: object) -> None:
    raise _Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        if args.command == "explore":
            return _explore(args)
        print(f"acoustic-slam {args.command}: {NOT_BUILT[args.command]} is not built yet; README.md says what exists.")
        return 0
    except AcousticSlamError as exc:
        print(f"acoustic-slam: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("acoustic-slam: interrupted (SIGINT); no partial output was left", file=sys.stderr)
        return 130
    except _Terminated:
        print("acoustic-slam: terminated (SIGTERM); no partial output was left", file=sys.stderr)
        return 143


if __name__ == "__main__":
    sys.exit(main())
