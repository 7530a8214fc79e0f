"""Settings of the ears, and the small helpers every part's settings are written with.

Each part of the system (frontend, association, each backend, planner, scenario) has one
frozen dataclass of the numbers a user could have reason to change; `evaluation.settings`
gathers them into one tree, prints it as commented TOML and reads partial TOML files. A field
is declared with `setting(default, doc, ...)`: the doc (its meaning and unit) is printed beside
it by `acoustic-slam config`, and the bounds are checked when the dataclass is built, so a bad
value fails with one line that names its key. Constants of nature and of the method that no
user would tune stay in the modules that use them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from frontend.errors import AcousticSlamError
from frontend.grouping import CHI2_GATE
from frontend.peaks import EXPECTED_SIGMAS, NOISE_SIGMAS


class FrontendMethod(enum.Enum):
    """How echoes are processed: the thesis's appendix A.3, or this project's."""

    THESIS = "thesis"
    DEFAULT = "default"


def setting(default: Any, doc: str, *, low: float | None = None, high: float | None = None, above: float | None = None,
            flag: str | None = None) -> Any:
    """A settings field: `default`, its meaning and unit `doc`, and optional bounds (`low` <=
    value <= `high`, `above` < value; each element of a tuple). `flag` is the command-line
    shortcut into it, named in error messages."""
    return field(default=default, metadata={"doc": doc, "low": low, "high": high, "above": above, "flag": flag})


def coerce_enum(instance: Any, name: str, kind: type[enum.Enum]) -> None:
    """Let a settings field of enum type be given as its value ('thesis'); refuse others."""
    value = getattr(instance, name)
    if not isinstance(value, kind):
        try:
            object.__setattr__(instance, name, kind(value))
        except ValueError:
            choices = ", ".join(str(m.value) for m in kind)
            raise AcousticSlamError(f"{setting_name(instance, name)} must be one of {choices}, got {value!r}") from None


def check_bounds(instance: Any) -> None:
    """Raise AcousticSlamError naming the first field of `instance` (a settings dataclass with
    a `SECTION`) that lies outside its bounds."""
    for f in fields(instance):
        value = getattr(instance, f.name)
        if value is None or isinstance(value, (bool, str, enum.Enum)):
            continue
        low, high, above = f.metadata.get("low"), f.metadata.get("high"), f.metadata.get("above")
        values = np.atleast_1d(np.asarray(value, dtype=np.float64))
        bad = (
            not np.all(np.isfinite(values))
            or (low is not None and np.any(values < low))
            or (high is not None and np.any(values > high))
            or (above is not None and np.any(values <= above))
        )
        if bad:
            raise AcousticSlamError(f"{setting_name(instance, f.name)} must be {_bounds_text(low, high, above)}, got {_shown(value)}")


def setting_name(instance: Any, name: str) -> str:
    """`section.key`, with its command-line flag where it has one: `--steps (scenario.steps)`."""
    key = f"{type(instance).SECTION}.{name}"
    flag = next(f.metadata.get("flag") for f in fields(instance) if f.name == name)
    return f"{flag} ({key})" if flag else key


def _bounds_text(low: float | None, high: float | None, above: float | None) -> str:
    parts = ["a finite number"]
    if above is not None:
        parts.append(f"> {above:g}")
    if low is not None:
        parts.append(f">= {low:g}")
    if high is not None:
        parts.append(f"<= {high:g}")
    return " ".join(parts[:1]) + (" " + " and ".join(parts[1:]) if parts[1:] else "")


def _shown(value: Any) -> str:
    if isinstance(value, tuple):
        return (";" if value and isinstance(value[0], tuple) else ",").join(_shown(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


@dataclass(frozen=True)
class FrontendSettings:
    """The ears: how echoes are picked, grouped and trusted."""

    SECTION: ClassVar[str] = "frontend"

    method: FrontendMethod = setting(
        FrontendMethod.DEFAULT, "echo processing: 'default' (this project's) or 'thesis' (appendix A.3)", flag="--frontend"
    )
    max_path_m: float = setting(20.0, "longest echo path searched (m), default method", above=0.0)
    max_peaks: int | None = setting(
        48, "past full_path_m the search ends before any channel's next peak once one has this many (default "
        "method): a reverberant room's dense late echoes cost time and are seldom first-order; unset: no end but "
        "max_path_m", above=0,
    )
    full_path_m: float = setting(
        8.0, "echo paths up to this (m) are searched in full, however many peaks they hold (walls within half of it)",
        low=0.0,
    )
    min_echo_path_m: float = setting(
        0.6, "echo paths shorter than this (m) are not searched: a wall within half of it would be inside the robot",
        low=0.0,
    )
    estimate_speed_of_sound: bool | None = setting(
        None, "the speed of sound from the direct sound instead of the array's (default method): unset, where it "
        "differs by more than 0.1 % and by more than its fit's residual explains (0.1 % false rate: microphones off "
        "their places bend it too, 1 mm by up to 1.5 %); true, wherever the fit leaves 0.02 samples RMS; false, never"
    )
    equalize_misfit: float | None = setting(
        0.01, "equalize the transducer chain with its own direct sound when the pulse model misfits that "
        "direct sound by more than this (RMS residual over amplitude; default method); unset: never", low=0.0,
    )
    max_latency_ms: float = setting(
        10.0, "the system's latency may reach this (ms): the direct sound shows it and it comes out of every echo "
        "(default method; 0: none assumed)", low=0.0,
    )
    detection_sigmas: float = setting(NOISE_SIGMAS, "a peak is an echo above this many noise standard deviations", above=0.0)
    diffuse_sigmas: float = setting(
        3.0, "where the room's diffuse tail is the floor, an echo must stand out of it by this many of its standard "
        "deviations (measured around the echo); through a 300-8000 Hz chain 3 hears 85 % of the walls near, 6 hears 71 %, "
        "2.5 no more than 3 and more false ones", above=0.0,
    )
    expected_sigmas: float = setting(
        EXPECTED_SIGMAS, "the lower threshold (noise standard deviations) near an echo the map predicts", above=0.0
    )
    timing_floor_samples: float = setting(
        0.005, "least model error on every echo's timing (samples), added to the noise-limited spread", low=0.0
    )
    sidelobe_refit: bool = setting(
        True, "where the pulse rings (a band-limited chain's sinc), time each echo again with its strong neighbours' "
        "sidelobes taken out: single looks at 30 dB 3 times more exact, but the factor graph's walls at 20 dB "
        "twice as far out (0.45 against 0.22 mm in the README's hybrid room)",
    )
    misfit_sigmas: float = setting(
        6.0, "a pulse fit leaving more residual than this many noise sigmas was bent by an unresolved arrival", above=0.0
    )
    blended_confidence: float = setting(
        0.3, "first-order confidence of a wall whose echo was bent by an unresolved arrival (times the other factors)",
        low=0.0, high=1.0,
    )
    bent_angle_sigma_deg: float = setting(
        1.0, "a wall whose echo was bent in one channel only keeps its confidence where the other three channels "
        "fix its direction within this standard deviation (degrees)", low=0.0,
    )
    phantom_confidence: float = setting(
        0.05, "first-order confidence of a wall whose echo was reflected behind or on a nearer wall of the same scan", low=0.0, high=1.0
    )
    front_margin_m: float = setting(
        0.05, "where an echo was reflected (halfway between the loudspeaker and its image) must lie this far (m) in "
        "front of every nearer observed wall: behind one it is a higher-order phantom, on one the echo of a "
        "right-angled corner or edge of the room (reflected on the edge), whether its other wall was heard or not; "
        "negative: that far behind is still taken for a wall",
    )
    image_tolerance_m: float | None = setting(
        0.1, "an echo whose image source lies this near (m; 2 % of its path where more) the loudspeaker mirrored "
        "in two or three nearer walls of the same scan, or in one and in a wall whose echo the response holds unheard, "
        "is a higher-order phantom (default method); unset: not tested",
        above=0.0,
    )
    grouping_chi2: float = setting(
        CHI2_GATE, "chi-square gate on the ranges of a group of peaks that one point source must explain", above=0.0
    )

    def __post_init__(self) -> None:
        coerce_enum(self, "method", FrontendMethod)
        check_bounds(self)
