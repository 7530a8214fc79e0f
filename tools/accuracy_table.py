"""Regenerate the README's accuracy table: 0/10/20/30 dB recording SNR x 0/1/2/5 % odometry
noise in a pyroomacoustics hybrid-engine room, the factor graph beside thesis-mode dead
reckoning and the Cramer-Rao bound for this array.

    .venv/bin/python tools/accuracy_table.py [STEPS]

Room 6 x 5 x 3 m, energy absorption 0.2, scattering 0.1, air absorption; start (1.5, 1.5, 1.2)
heading +x; one MLS-15 period a step; odometry "k %" is k % of the distance and k degrees per
metre driven; STEPS moves (default 200, the first 20 listening). The bound is one look's, for
the wall followed at 1.5 m, from the echo SNR measured on the run's first recording (the
deconvolved response's noise floor and that wall's echo amplitude). Two runs a cell, on two
processes; about 25 minutes here. Rewrites README.md between `<!-- accuracy:begin -->` and
`<!-- accuracy:end -->`.
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from evaluation.explore import first_order_delays, run_exploration, simulated_world  # noqa: E402
from evaluation.settings import BackendSelection, Scenario, Settings  # noqa: E402
from frontend import impulse_responses  # noqa: E402
from frontend.array import DEFAULT_ARRAY  # noqa: E402
from frontend.bounds import pulse_timing_crb_samples, wall_crb  # noqa: E402
from frontend.direct_sound import measure_direct_sound  # noqa: E402
from frontend.peaks import noise_sigma  # noqa: E402
from frontend.settings import FrontendMethod, FrontendSettings  # noqa: E402
from sim.engines import Engine  # noqa: E402
from tools.readme_markers import replace_between  # noqa: E402

SNR_DB = (0.0, 10.0, 20.0, 30.0)
ODOMETRY_PERCENT = (0.0, 1.0, 2.0, 5.0)
BEGIN, END = "<!-- accuracy:begin -->", "<!-- accuracy:end -->"


def scenario(snr: float, odometry: float, steps: int, backend: BackendSelection) -> Scenario:
    return Scenario(room=(6.0, 5.0, 3.0), start=(1.5, 1.5, 1.2), steps=steps, engine=Engine.PYROOMACOUSTICS,
                    absorption=0.2, scattering=0.1, snr_db=snr, odometry_noise=(odometry / 100.0, odometry),
                    backend=backend, seed=1)


def bound(snr: float) -> tuple[float, float]:
    """One look's offset (m) and normal (deg) bound for the wall on the right at the start."""
    world, excitation = simulated_world(Settings(scenario(snr, 0.0, 1, BackendSelection.FACTOR_GRAPH)))
    rirs = impulse_responses(world.measure(), excitation)
    noise = float(np.median(noise_sigma(rirs[:, rirs.shape[1] // 2:])))
    bandwidth = measure_direct_sound(rirs, DEFAULT_ARRAY, DEFAULT_ARRAY.fs, DEFAULT_ARRAY.c).bandwidth
    planes = world.room.planes
    pose = world.truth_array()[0]
    wall = 2  # south, y = 0: on the right of a robot heading +x
    delays = first_order_delays(planes[wall:wall + 1], pose, DEFAULT_ARRAY)[0]
    amplitude = float(np.median([np.max(np.abs(h[int(t) - 2:int(t) + 3])) for h, t in zip(rirs, delays)]))
    sigma_r = pulse_timing_crb_samples(amplitude, noise, bandwidth) * DEFAULT_ARRAY.c / DEFAULT_ARRAY.fs
    normal = np.array([0.0, 1.0, 0.0])  # the wall's normal in the robot frame (heading +x)
    offset, angle = wall_crb(normal, float(planes[wall, :3] @ pose[:3] + planes[wall, 3]), sigma_r)
    return offset, float(np.degrees(angle))


def cell(arguments: tuple[float, float, int]) -> dict:
    snr, odometry, steps = arguments
    graph = run_exploration(Settings(scenario(snr, odometry, steps, BackendSelection.FACTOR_GRAPH))).report()
    thesis = run_exploration(Settings(scenario(snr, odometry, steps, BackendSelection.DEAD_RECKONING),
                                      frontend=FrontendSettings(method=FrontendMethod.THESIS))).report()
    offset_bound, angle_bound = bound(snr)
    g, t = graph["backends"]["factor_graph"], thesis["backends"]["dead_reckoning"]
    return {"snr": snr, "odometry": odometry, "offset": g["wall_offset_rmse_m"], "angle": g["wall_angle_rmse_deg"],
            "ate": g["ate_rmse_m"], "found": g["walls_found"], "false": g["false_walls"], "thesis_map": t["map_rms_m"],
            "thesis_ate": t["ate_rmse_m"], "offset_bound": offset_bound, "angle_bound": angle_bound,
            "collisions": graph["planner"]["collisions"]}


def _m(value: float | None) -> str:
    return "-" if value is None else (f"{1e3 * value:.2f} mm" if value < 0.1 else f"{value:.3f} m")


def _deg(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f} deg"


def table(rows: list[dict]) -> str:
    lines = ["| SNR | odometry | factor graph: wall offset RMS | angle RMS | ATE | planes found / false | "
             "thesis mode (dead reckoning): map RMS | its ATE | bound, one look: offset | angle |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['snr']:.0f} dB | {r['odometry']:.0f} % | {_m(r['offset'])} | "
                     f"{_deg(r['angle'])} | "
                     f"{_m(r['ate'])} | {r['found']} / {r['false']} | {_m(r['thesis_map'])} | {_m(r['thesis_ate'])} | "
                     f"{_m(r['offset_bound'])} | {r['angle_bound']:.3f} deg |")
    return "\n".join(lines)


def main(steps: int) -> None:
    grid = [(snr, odometry, steps) for snr in SNR_DB for odometry in ODOMETRY_PERCENT]
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(cell, grid))
    text = table(rows)
    print(text)
    replace_between(ROOT / "README.md", BEGIN, END, text)
    print("rewrote README.md between the markers")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)
