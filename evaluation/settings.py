"""The settings tree: every part's settings in one frozen dataclass, as TOML in and out.

`Settings` holds one section per part: `scenario` (the simulated world and run), `frontend`,
`association`, `factor_graph`, `ekf` and `planner`. `acoustic-slam config` prints the defaults
as commented TOML (`to_toml`); `--config FILE` applies a partial TOML file, or the `settings`
of an earlier run's report.json (`load_settings`); the command-line flags are shortcuts into
the tree (`apply_overrides`). Every report records the whole resolved tree, so a run can be
repeated from its report alone. The model is KISS-ICP's `config/` package.
"""

from __future__ import annotations

import enum
import json
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from frontend.errors import AcousticSlamError
from frontend.settings import FrontendSettings, check_bounds, coerce_enum, setting, setting_name
from slam.association import AssociationSettings
from slam.backends import BackendKind
from slam.ekf import EkfSettings
from slam.factor_graph import FactorGraphSettings
from sim import PolygonRoom, Pulse, ShoeboxRoom
from sim.engines import Engine
from slam.planner import PlannerSettings


class Excitation(enum.Enum):
    """What the loudspeaker plays: a maximum length sequence, an exponential sine sweep as
    long as its period (50 Hz to 20 kHz), or the ideal impulse (whose recording is the RIR
    itself)."""

    MLS = "mls"
    SWEEP = "sweep"
    IDEAL = "ideal"


class BackendSelection(enum.Enum):
    """Which backends run: one, or all of them (the first steers the planner)."""

    ALL = "all"
    FACTOR_GRAPH = "factor-graph"
    EKF = "ekf"
    DEAD_RECKONING = "dead-reckoning"

    def kinds(self) -> tuple[BackendKind, ...]:
        """The backends this selection runs, the one that steers first."""
        return tuple(BackendKind) if self is BackendSelection.ALL else (BackendKind(self.value),)


@dataclass(frozen=True)
class Scenario:
    """The simulated world and the run: the thesis text's scenario by default."""

    SECTION: ClassVar[str] = "scenario"

    room: tuple[float, float, float] = setting((10.0, 10.0, 10.0), "shoebox room: length, width, height (m)", flag="--room")
    start: tuple[float, float, float] = setting(
        (1.5, 1.5, 5.0), "start of the array's base centre (m, from a room corner)", flag="--start"
    )
    heading_deg: float = setting(0.0, "start heading from +x (degrees)", flag="--heading")
    steps: int = setting(1000, "moves (steps + 1 measurements; 0: one measurement where the robot starts)", low=0, flag="--steps")
    excitation: Excitation = setting(
        Excitation.MLS,
        "played signal: 'mls' (a maximum length sequence), 'sweep' (an exponential sine sweep as long as the MLS period, 50 Hz"
        " to 20 kHz) or 'ideal' (the true RIRs)",
        flag="--excitation",
    )
    mls_order: int = setting(15, "MLS order m: 2^m - 1 samples a period", low=3, high=18, flag="--mls-order")
    snr_db: float | None = setting(None, "recording SNR (dB); unset: noiseless", flag="--snr-db")
    odometry_noise: tuple[float, float] = setting(
        (0.0, 0.0), "odometry error per metre driven: translation std (fraction), heading std (degrees)",
        low=0.0, flag="--odometry-noise",
    )
    backend: BackendSelection = setting(
        BackendSelection.ALL, "which backends run: 'all', 'factor-graph', 'ekf' or 'dead-reckoning' (the first steers)",
        flag="--backend",
    )
    seed: int = setting(0, "random seed: a run is reproducible bit for bit", low=0, flag="--seed")
    reflection: float = setting(0.2, "pressure reflection coefficient of every wall", above=-1.0, high=0.999999, flag="--reflection")
    absorption: float | None = setting(
        None, "energy absorption of every wall, instead of the reflection (reflection = sqrt(1 - absorption))",
        low=0.0, high=1.0, flag="--absorption",
    )
    image_order: int = setting(2, "built-in engine: image sources per axis and side, (2n+1)^3 in all", low=0, high=10)
    diffuse_tail: bool = setting(
        False, "built-in engine: add the diffuse tail of the orders the image sources leave out (Eyring's RT60)",
        flag="--diffuse-tail",
    )
    pulse: Pulse | None = setting(
        None, "built-in engine: how an arrival between two samples is drawn: 'peterson' (thesis eq. 2.3, a sinc kept "
        "over 5 samples: the default frontend's own model), 'sinc' (pyroomacoustics' windowed sinc over 81 samples, "
        "as a physical arrival) or 'rounded' (the nearest sample); unset: 'sinc' where a transducer band or the "
        "loudspeaker's low-pass filters the arrivals (a truncated pulse's shape changes with where it falls between "
        "samples, and a filter shows that), else 'peterson'", flag="--pulse",
    )
    engine: Engine = setting(
        Engine.BUILTIN, "'builtin' (image sources) or 'pyroomacoustics' (hybrid: image sources and ray tracing)",
        flag="--engine",
    )
    scattering: float = setting(0.1, "pyroomacoustics: energy scattering of every wall", low=0.0, high=1.0,
                                flag="--scattering")
    material: str | None = setting(
        None, "pyroomacoustics: a material of its database for every wall (frequency dependent; overrides absorption)",
        flag="--material",
    )
    hybrid_order: int = setting(3, "pyroomacoustics: image sources up to this order, the ray tracer does the rest",
                                low=0, high=20)
    rays: int = setting(2000, "pyroomacoustics: rays traced from the loudspeaker at every step (0: image sources only)",
                        low=0)
    loudspeaker_distortion: float | None = setting(
        None, "simulated loudspeaker: its low-pass (4 kHz) and this much harmonic distortion (0.02: 2 %); unset: ideal",
        low=0.0, high=1.0, flag="--loudspeaker-distortion",
    )
    latency_ms: float = setting(0.0, "simulated system latency: every arrival this much later (ms, whole samples)",
                                low=0.0, high=100.0, flag="--latency")
    microphone_error_mm: float = setting(
        0.0, "simulated microphone position error: each microphone off its nominal place by this std per axis (mm)",
        low=0.0, high=50.0, flag="--microphone-error",
    )
    speed_of_sound: float | None = setting(
        None, "the simulated air's speed of sound (m/s; the robot assumes the array's 343); unset: the same",
        above=200.0, high=450.0, flag="--speed-of-sound",
    )
    room_polygon: tuple[tuple[float, float], ...] | None = setting(
        None, "a room that is not a box: its floor plan's corners x,y counter-clockwise (m), with --height; "
        "needs --engine pyroomacoustics; unset: the shoebox --room", flag="--room-polygon",
    )
    height: float | None = setting(None, "the polygon room's floor-to-ceiling height (m)", above=0.0, flag="--height")
    transducer_band: tuple[float, float] | None = setting(
        None, "the loudspeaker and microphone chain as a band-pass LO,HI (Hz, 4th-order Butterworth); unset: broadband",
        above=0.0, flag="--transducer-band",
    )

    @property
    def arrival_pulse(self) -> Pulse:
        """How the built-in engine draws an arrival (`pulse`, or as its unset value says)."""
        if self.pulse is not None:
            return self.pulse
        filtered = self.transducer_band is not None or self.loudspeaker_distortion is not None
        return Pulse.SINC if filtered else Pulse.PETERSON

    @property
    def wall_reflection(self) -> float:
        """The pressure reflection coefficient the walls have (from `absorption` if given)."""
        return self.reflection if self.absorption is None else float(np.sqrt(1.0 - self.absorption))

    def __post_init__(self) -> None:
        coerce_enum(self, "excitation", Excitation)
        coerce_enum(self, "backend", BackendSelection)
        coerce_enum(self, "engine", Engine)
        if self.pulse is not None:
            coerce_enum(self, "pulse", Pulse)
        check_bounds(self)
        self._check_engine_options()
        if self.room_polygon is not None or self.height is not None:
            self._check_polygon()
            return
        room, start = np.asarray(self.room), np.asarray(self.start)
        if np.all(room > 0) and not (np.all(start > 0) and np.all(start < room)):
            default = _default_of(Scenario, "start")
            hint = f"; --start defaults to {_text(default)}: give one inside the room" if self.start == default else ""
            raise AcousticSlamError(
                f"{setting_name(self, 'start')} {_text(self.start)} lies outside the room {_text(self.room)}{hint}"
            )

    def _check_engine_options(self) -> None:
        """Refuse an option the chosen engine would silently leave out."""
        if self.engine is Engine.BUILTIN and self.material is not None:
            raise AcousticSlamError(f"{setting_name(self, 'material')} needs --engine pyroomacoustics: the built-in "
                                    "engine's walls have one reflection coefficient")
        if self.engine is Engine.PYROOMACOUSTICS and self.diffuse_tail:
            raise AcousticSlamError(f"{setting_name(self, 'diffuse_tail')} is the built-in engine's: pyroomacoustics' "
                                    "ray tracer draws the room's own tail")
        if self.engine is Engine.PYROOMACOUSTICS and self.pulse is not None:
            raise AcousticSlamError(f"{setting_name(self, 'pulse')} is the built-in engine's: pyroomacoustics draws "
                                    "every arrival as its own windowed sinc")

    def _check_polygon(self) -> None:
        if self.room_polygon is None or self.height is None:
            raise AcousticSlamError("--room-polygon and --height go together: a floor plan and its height")
        if self.engine is not Engine.PYROOMACOUSTICS:
            raise AcousticSlamError("--room-polygon needs --engine pyroomacoustics (the built-in engine's rooms are boxes)")
        room = self.world_room()
        if not room.contains(self.start):
            raise AcousticSlamError(f"{setting_name(self, 'start')} {_text(self.start)} lies outside the room polygon")

    def world_room(self) -> ShoeboxRoom | PolygonRoom:
        """The room this scenario's robot is in: the polygon extruded, else the shoebox."""
        if self.room_polygon is not None and self.height is not None:
            return PolygonRoom(self.room_polygon, self.height, self.wall_reflection)
        return ShoeboxRoom(self.room, self.wall_reflection)


@dataclass(frozen=True)
class Settings:
    """Every setting of a run, one section per part."""

    scenario: Scenario = field(default_factory=Scenario)
    frontend: FrontendSettings = field(default_factory=FrontendSettings)
    association: AssociationSettings = field(default_factory=AssociationSettings)
    factor_graph: FactorGraphSettings = field(default_factory=FactorGraphSettings)
    ekf: EkfSettings = field(default_factory=EkfSettings)
    planner: PlannerSettings = field(default_factory=PlannerSettings)


def _default_of(kind: type, name: str) -> Any:
    return next(f.default for f in fields(kind) if f.name == name)


def _text(value: Any) -> str:
    return ",".join(f"{v:g}" for v in value)


def to_dict(settings: Settings) -> dict[str, dict[str, Any]]:
    """The tree as plain data (enums by value, tuples as lists): what report.json holds."""
    return json.loads(json.dumps({s.name: _section_values(getattr(settings, s.name)) for s in fields(settings)}))


def _section_values(section: Any) -> dict[str, Any]:
    return {f.name: _plain(getattr(section, f.name)) for f in fields(section)}


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


#: TOML has no null: this string unsets an optional key (JSON's `null` does too).
UNSET = "none"


def to_toml(settings: Settings | None = None) -> str:
    """The tree as commented TOML: each key with its meaning and unit above it. An unset
    optional value is written commented out; a set one that may be unset says how."""
    settings = settings or Settings()
    lines = ["# acoustic-slam settings: pass a file with any part of this to --config.", ""]
    for section_field in fields(settings):
        section = getattr(settings, section_field.name)
        lines.append(f"[{section_field.name}]")
        kinds = typing.get_type_hints(type(section))
        for f in fields(section):
            flag = f.metadata.get("flag")
            value = getattr(section, f.name)
            optional = type(None) in typing.get_args(kinds[f.name])
            lines.append(f"# {f.metadata.get('doc', '')}" + (f" (flag {flag})" if flag else "")
                         + (f' ("{UNSET}" unsets it)' if optional and value is not None else ""))
            lines.append(f"# {f.name} =" if value is None else f"{f.name} = {_toml_value(_plain(value))}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def load_settings(path: Path, base: Settings | None = None) -> Settings:
    """`base` (the defaults) with the settings of a file applied: a partial TOML file, or an
    earlier run's report.json (its `settings`).

    Raises
    ------
    AcousticSlamError
        One line naming the file and what is wrong: unreadable, not TOML, an unknown section
        or key, a value of the wrong type or out of range.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise AcousticSlamError(f"--config {path}: cannot read it ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        if path.suffix == ".json":
            report = json.loads(text)
            mapping = report.get("settings") if isinstance(report, dict) else None
            if not isinstance(mapping, dict):
                raise AcousticSlamError(f"--config {path}: a JSON file must be a report.json holding 'settings'")
        else:
            mapping = tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise AcousticSlamError(f"--config {path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'} ({exc})") from None
    try:
        return apply_mapping(base or Settings(), mapping)
    except AcousticSlamError as exc:
        raise AcousticSlamError(f"--config {path}: {exc}") from None


def apply_mapping(settings: Settings, mapping: Mapping[str, Any]) -> Settings:
    """`settings` with the sections and keys of `mapping` (as TOML or JSON gives them) applied."""
    sections = {f.name for f in fields(settings)}
    changed = {}
    for name, values in mapping.items():
        if name not in sections:
            raise AcousticSlamError(f"unknown section [{name}]: the sections are {', '.join(sorted(sections))}")
        if not isinstance(values, Mapping):
            raise AcousticSlamError(f"[{name}] must be a table of settings")
        changed[name] = apply_section(getattr(settings, name), dict(values))
    return replace(settings, **changed)


def apply_section(section: Any, values: Mapping[str, Any]) -> Any:
    """One section with `values` (key -> plain value) applied, each converted to its field's
    type; the section's own checks then run on the result."""
    kinds = typing.get_type_hints(type(section))
    known = {f.name for f in fields(section)}
    converted = {}
    for key, value in values.items():
        if key not in known:
            raise AcousticSlamError(f"unknown setting {type(section).SECTION}.{key}")
        converted[key] = _convert(value, kinds[key], f"{type(section).SECTION}.{key}")
    return replace(section, **converted)


def apply_overrides(settings: Settings, overrides: Mapping[str, Any]) -> Settings:
    """`settings` with dotted keys (`scenario.steps`) set to values, e.g. from flags."""
    mapping: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        mapping.setdefault(section, {})[name] = _plain(value)
    return apply_mapping(settings, mapping)


def setting_keys(settings: Settings | None = None) -> list[str]:
    """Every dotted key of the tree, `scenario.room` ... `planner.creep_m`."""
    settings = settings or Settings()
    return [f"{s.name}.{f.name}" for s in fields(settings) for f in fields(getattr(settings, s.name))]


def _convert(value: Any, kind: Any, key: str) -> Any:
    """A TOML or JSON value as the field type `kind`, or a one-line error naming `key`."""
    origin, arguments = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if type(None) in arguments and (value is None or value == UNSET):
            return None
        (kind,) = [a for a in arguments if a is not type(None)]
        return _convert(value, kind, key)
    if origin is tuple and len(arguments) == 2 and arguments[1] is Ellipsis:  # any length
        if not isinstance(value, (list, tuple)):
            raise AcousticSlamError(f"{key} must be a list, got {value!r}")
        return tuple(_convert(v, arguments[0], key) for v in value)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != len(arguments):
            raise AcousticSlamError(f"{key} must be a list of {len(arguments)} numbers, got {value!r}")
        return tuple(_convert(v, a, key) for v, a in zip(value, arguments))
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        choices = [str(m.value) for m in kind]
        if value not in choices:
            raise AcousticSlamError(f"{key} must be one of {', '.join(choices)}, got {value!r}")
        return kind(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise AcousticSlamError(f"{key} must be true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise AcousticSlamError(f"{key} must be a whole number, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise AcousticSlamError(f"{key} must be a number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise AcousticSlamError(f"{key} must be a string, got {value!r}")
        return value
    raise TypeError(f"no conversion for {key}: {kind!r}")  # a field type this module does not know: a bug
