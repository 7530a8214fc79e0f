"""The `acoustic-slam` command line: parses, calls one library function, prints.

The scenario flags are shortcuts into the settings tree (`evaluation.settings`): each is
declared on its field there (`flag=`), and its default and help are the field's.
"""

from __future__ import annotations

import argparse
import enum
import signal
import sys
import threading
import typing
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any, NoReturn

from evaluation.version import package_version
from frontend.errors import AcousticSlamError



class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit status 2
        print(f"acoustic-slam: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _numbers(count: int, kind: type) -> Any:
    def parse(text: str) -> tuple[Any, ...]:
        try:
            values = tuple(kind(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers, got {text!r}") from None
        if len(values) != count:
            raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers, got {text!r}")
        return values

    return parse


def _corners(text: str) -> tuple[tuple[float, float], ...]:
    """A floor plan "x1,y1;x2,y2;..." as pairs (at least three, checked by the room)."""
    pair = _numbers(2, float)
    return tuple(pair(corner) for corner in text.split(";") if corner.strip())


def _shown(value: Any) -> str:
    if isinstance(value, enum.Enum):
        return str(value.value)
    if isinstance(value, tuple):
        return ",".join(f"{v:g}" for v in value)
    return "unset" if value is None else str(value)


def _add_setting_flags(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
    """A flag for every settings field that declares one; its value lands in `dest` = the
    dotted key, and stays None unless given (the tree keeps the one copy of the defaults)."""
    from evaluation.settings import Settings

    tree = Settings()
    for section in fields(tree):
        values = getattr(tree, section.name)
        hints = typing.get_type_hints(type(values))
        for f in fields(values):
            flag = f.metadata.get("flag")
            if not flag or flag in skip:
                continue
            kind = hints[f.name]
            arguments = [a for a in typing.get_args(kind) if a is not type(None)]
            kind = arguments[0] if typing.get_origin(kind) is not tuple and arguments else kind
            shown = f"{f.metadata['doc']} (default: {_shown(getattr(values, f.name))})"
            options: dict[str, Any] = {"dest": f"{section.name}.{f.name}", "default": None,
                                       "help": shown.replace("%", "%%")}  # argparse formats help with %
            if typing.get_origin(kind) is tuple and typing.get_args(kind)[-1] is Ellipsis:  # x,y;x,y;...
                options.update(type=_corners, metavar="X1,Y1;X2,Y2;...")
            elif typing.get_origin(kind) is tuple:
                element = typing.get_args(kind)[0]
                options.update(type=_numbers(len(typing.get_args(kind)), element), metavar=_metavar(f.name, kind))
            elif kind is bool:  # a switch: given, it sets the key true
                options.update(action="store_const", const=True)
            elif isinstance(kind, type) and issubclass(kind, enum.Enum):
                options.update(choices=[m.value for m in kind])
            else:
                options.update(type=kind, metavar=_metavar(f.name, kind))
            parser.add_argument(flag, **options)


def _metavar(name: str, kind: Any) -> str:
    return {"room": "L,W,H", "start": "X,Y,Z", "odometry_noise": "T,R", "heading_deg": "DEG", "snr_db": "DB"}.get(
        name, "N" if kind is int else "X"
    )


def build_parser() -> argparse.ArgumentParser:
    """The parser of every sub-command; its scenario flags come from the settings tree."""
    parser = _Parser(prog="acoustic-slam", description="A robot that maps a room by listening to its own echoes.")
    parser.add_argument("--version", action="version", version=f"acoustic-slam {package_version()}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    explore = commands.add_parser("explore", help="online simulated exploration (no flags: the thesis scenario)")
    _add_setting_flags(explore)
    explore.add_argument("--config", type=Path, default=None, metavar="FILE",
                         help="settings file: a partial TOML tree (see 'acoustic-slam config') or an earlier report.json")
    explore.add_argument("--out", type=Path, default=None, help="output directory (default: runs/<timestamp>)")
    explore.add_argument("--animate", action="store_true", help="also write exploration.gif: the map growing")
    record = commands.add_parser("record", help="simulate a run and save every measurement as a SOFA dataset")
    _add_setting_flags(record)
    record.add_argument("--config", type=Path, default=None, metavar="FILE", help="settings file (see explore)")
    record.add_argument("--out", type=Path, required=True, metavar="FILE.sofa", help="the SOFA file to write")
    evaluate = commands.add_parser("evaluate", help="replay a SingleRoomMIMOSRIR dataset through the frontend and backends")
    evaluate.add_argument("dataset", type=Path, metavar="FILE.sofa", help="the dataset (ours or any other tool's)")
    evaluate.add_argument("--odometry-noise", dest="scenario.odometry_noise", type=_numbers(2, float), default=None,
                          metavar="T,R", help="synthesize odometry from the recorded poses with this error per metre "
                          "(T fraction, R degrees), and model it so in the backends (default: the file's odometry, "
                          "else 0,0)")
    evaluate.add_argument("--seed", dest="scenario.seed", type=int, default=None, help="seed of synthesized odometry")
    evaluate.add_argument("--frontend", dest="frontend.method", choices=["thesis", "default"], default=None,
                          help="echo processing (default: the file's, else default)")
    evaluate.add_argument("--backend", dest="scenario.backend", choices=["all", "factor-graph", "ekf", "dead-reckoning"],
                          default=None, help="which backends run (default: the file's, else all)")
    evaluate.add_argument("--config", type=Path, default=None, metavar="FILE", help="settings file (see explore)")
    evaluate.add_argument("--out", type=Path, default=None, help="output directory (default: runs/<timestamp>)")
    sweep = commands.add_parser("sweep", help="many random rooms x noise draws x settings on Dask; resumable")
    sweep.add_argument("--rooms", type=int, default=None, help="random shoeboxes (sides 3-15 m, heights 2.5-10 m)")
    sweep.add_argument("--seeds", type=int, default=1, help="noise draws per room (default: 1)")
    sweep.add_argument("--snr-db", dest="sweep_snr", default=None, metavar="S1,S2",
                       help="recording SNRs to sweep (dB; 'none': noiseless) (default: the scenario's)")
    sweep.add_argument("--odometry-noise", dest="sweep_odometry", default=None, metavar="T,R;T,R",
                       help="odometry noise levels to sweep, ';' between levels (default: the scenario's)")
    sweep.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=V1,V2",
                       help="a settings key and its values to sweep (repeatable)")
    sweep.add_argument("--datasets", nargs="+", type=Path, default=(), metavar="FILE",
                       help="evaluate these recorded files instead of simulating rooms")
    sweep.add_argument("--workers", type=int, default=2, help="local cluster: worker processes, one thread each")
    sweep.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="use a running Dask scheduler")
    sweep.add_argument("--seed", dest="sweep_seed", type=int, default=0, help="seed of the rooms and of the noise draws")
    _add_setting_flags(sweep, skip=("--snr-db", "--odometry-noise", "--seed"))
    sweep.add_argument("--config", type=Path, default=None, metavar="FILE", help="settings file (see explore)")
    sweep.add_argument("--out", type=Path, required=True, help="the sweep's directory (rerun it to resume)")
    reproduce = commands.add_parser("reproduce", help="the thesis's Tables 4.1-4.4 and 5.1 beside this project's figures")
    reproduce.add_argument("--table", dest="tables", action="append", default=None, metavar="T",
                           help="4.1, 4.2, 4.3, 4.4 or 5.1 (repeatable; default: all)")
    reproduce.add_argument("--out", type=Path, default=None, help="output directory (default: runs/<timestamp>)")
    commands.add_parser("config", help="print every setting's default as commented TOML")
    return parser


def resolve_settings(args: argparse.Namespace, base: Any = None) -> Any:
    """The settings tree of a command: `base` (the defaults), then --config, then the flags."""
    from evaluation.settings import Settings, apply_overrides, load_settings
    from sim.engines import Engine

    base = base or Settings()
    settings = load_settings(args.config, base) if args.config is not None else base
    given = {key: value for key, value in vars(args).items() if "." in key and value is not None}
    if "scenario.reflection" in given:
        if "scenario.absorption" in given:
            raise AcousticSlamError("--reflection and --absorption both set every wall: give one of them")
        given["scenario.absorption"] = None  # a --config file's absorption would shadow the flag
    resolved = apply_overrides(settings, given)
    if "scenario.scattering" in given and resolved.scenario.engine is not Engine.PYROOMACOUSTICS:
        raise AcousticSlamError("--scattering needs --engine pyroomacoustics: the built-in engine scatters nothing "
                                "(its late reverberation is --diffuse-tail)")
    return resolved


def _progress_bar(total: int, what: str) -> tuple[Any, Any]:
    """A progress callback whose bar appears with the first step done (so bad input shows
    none), and a function that closes it."""
    from tqdm import tqdm

    bars: list[tqdm] = []

    def progress(step: int) -> None:
        if not bars:
            bars.append(tqdm(total=total, desc=what, unit="step", file=sys.stderr))
        bars[0].update(1)

    def close() -> None:
        for bar in bars:
            bar.close()

    return progress, close


def _record(args: argparse.Namespace) -> int:
    from evaluation.replay import record

    settings = resolve_settings(args)
    progress, close = _progress_bar(settings.scenario.steps, "recording")
    try:
        result = record(settings, args.out, progress=progress)
    finally:
        close()
    print(_table(result.report()))
    print(f"wrote {args.out}: {result.steps + 1} measurements")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from evaluation.explore import default_out_dir
    from evaluation.replay import dataset_header, evaluate, settings_for
    from evaluation.settings import Settings

    header = dataset_header(args.dataset)
    settings = resolve_settings(args, settings_for(header, Settings()))
    out = args.out or default_out_dir()
    progress, close = _progress_bar(header.measurements - 1, "evaluating")
    try:
        result = evaluate(args.dataset, settings, out, odometry_given=getattr(args, "scenario.odometry_noise") is not None,
                          progress=progress)
    finally:
        close()
    print(_table(result.report()))
    print(f"wrote {out / 'report.json'}")
    return 0


def _explore(args: argparse.Namespace) -> int:
    from evaluation.explore import default_out_dir, explore

    settings = resolve_settings(args)
    out = args.out or default_out_dir()
    progress, close = _progress_bar(settings.scenario.steps, "exploring")
    try:
        result = explore(settings, out, progress=progress, animate=args.animate)
    finally:
        close()
    print(_table(result.report()))
    print(f"wrote {out / 'report.json'}")
    return 0


def _config(args: argparse.Namespace) -> int:
    from evaluation.settings import to_toml

    print(to_toml(), end="")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from evaluation.explore import default_out_dir
    from evaluation.reproduce import TABLES, format_tables, progress_steps, write_reproduction

    tables = tuple(args.tables or TABLES)
    out = args.out or default_out_dir()
    progress, close = _progress_bar(progress_steps(tables), "reproducing")
    try:
        rows = write_reproduction(out, tables, progress=progress)
    finally:
        close()
    print(format_tables(rows))
    print(f"wrote {out / 'reproduce.json'}, {out / 'figure_4_16.png'}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from evaluation.sweep import SweepGrid, parse_values, plan_tasks, run_sweep

    settings = resolve_settings(args)
    try:
        snr = (settings.scenario.snr_db,) if args.sweep_snr is None else tuple(
            None if v.strip().lower() == "none" else float(v) for v in args.sweep_snr.split(",") if v.strip())
        odometry = (settings.scenario.odometry_noise,) if args.sweep_odometry is None else tuple(
            _numbers(2, float)(level) for level in args.sweep_odometry.split(";") if level.strip())
    except (ValueError, argparse.ArgumentTypeError) as exc:
        raise AcousticSlamError(f"--snr-db or --odometry-noise: {exc}") from None
    sets = []
    for item in args.sets:
        key, equals, values = item.partition("=")
        if not equals:
            raise AcousticSlamError(f"--set {item}: write KEY=V1,V2")
        sets.append((key.strip(), parse_values(values) if values.strip() else ()))
    datasets = tuple(str(Path(p).resolve()) for p in args.datasets)
    rooms = args.rooms if args.rooms is not None else (0 if datasets else 1)
    grid = SweepGrid(rooms, args.seeds, snr, odometry, tuple(sets), datasets)
    tasks = plan_tasks(settings, grid, args.sweep_seed, synthesize_odometry=args.sweep_odometry is not None)
    progress, close = _progress_bar(len(tasks), "sweeping")
    try:
        summary = run_sweep(tasks, args.out, workers=args.workers, scheduler=args.scheduler,
                            progress=lambda done, total: progress(done))
    finally:
        close()
    print(f"{summary['tasks']} tasks ({summary['failed']} failed); wrote {args.out / 'results.jsonl'}, "
          f"{args.out / 'summary.json'}, {args.out / 'summary.png'}")
    return 0


def _fmt(value: float | None, digits: int = 4) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _count(value: int | None) -> str:
    return "-" if value is None else str(value)


def _table(report: dict) -> str:
    rows = [("backend", "map RMS m", "ATE m", "wall offset m", "wall angle deg", "walls found", "false walls",
             "offset aligned m")]
    for name, scores in report["backends"].items():
        aligned = (scores.get("aligned") or {}).get("wall_offset_rmse_m")
        rows.append((name, _fmt(scores["map_rms_m"]), _fmt(scores["ate_rmse_m"]), _fmt(scores["wall_offset_rmse_m"]),
                     _fmt(scores["wall_angle_rmse_deg"], 3), _count(scores["walls_found"]), _count(scores["false_walls"]),
                     _fmt(aligned)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)) for row in rows]
    planner = report["planner"]
    lines.append(f"planner: collisions {'-' if planner['collisions'] is None else planner['collisions']}, min clearance {_fmt(planner['min_clearance_m'], 2)} m, "
                 f"perimeter coverage {_fmt(planner['perimeter_coverage'], 2)}")
    stages = ", ".join(f"{stage} {report['timing_ms'][stage]['median']:.1f}" for stage in ("simulate", "frontend", "backend", "planner"))
    lines.append(f"time: {report['wall_time_s']:.1f} s; per step, median ms: {stages}")
    return "\n".join(lines)


class _Terminated(BaseException):
    """SIGTERM, raised where the program is so that its clean-up runs as for Ctrl-C."""


def _on_sigterm(number: int, frame: object) -> None:
    raise _Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line `argv`; returns the exit status (2 for bad input, 130/143 when
    interrupted)."""
    args = build_parser().parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        commands = {"explore": _explore, "record": _record, "evaluate": _evaluate, "sweep": _sweep,
                    "reproduce": _reproduce, "config": _config}
        return commands[args.command](args)  # argparse accepts these commands only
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
