"""The plane factor's covariance convention, measured: the factor graph on noisy thesis-room
runs (`--odometry-noise 0.02,2 --snr-db 20`, 1000 steps) with the covariance carried in the
factor's own error convention (the code) and with its normal-offset cross terms reversed (the
convention the code used before, patched in here for the comparison only).

Printed per seed: map RMS and ATE as the report gives them, the ATE after the best planar
rotation and translation (the map's shape), and that rotation (mrad): the part of the error
that only the first steps' observations decide.

    .venv/bin/python benchmarks/bench_plane_convention.py [SEEDS] [START_LISTENS]
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

import slam.factor_graph as factor_graph
from evaluation.explore import run_exploration
from evaluation.settings import Scenario, Settings

REVERSED = np.diag([-1.0, -1.0, 1.0])


def aligned(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """ATE after the least-squares planar rotation and translation, and the rotation (rad)."""
    p, q = estimate[:, :2] - estimate[:, :2].mean(0), truth[:, :2] - truth[:, :2].mean(0)
    u, _, vt = np.linalg.svd(p.T @ q)
    rotation = vt.T @ np.diag([1.0, np.sign(np.linalg.det(vt.T @ u.T))]) @ u.T
    residual = p @ rotation.T - q
    return float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))), float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def run(seed: int, listens: int) -> tuple[float, float, float, float]:
    settings = Settings(Scenario(odometry_noise=(0.02, 2.0), snr_db=20.0, seed=seed, backend="factor-graph"))
    settings = replace(settings, planner=replace(settings.planner, start_listens=listens))
    result = run_exploration(settings)
    graph = result.backends[0]
    shape, rotation = aligned(graph.poses, result.truth)
    return graph.scores.map_rms_m or np.nan, graph.scores.ate_rmse_m or np.nan, shape, rotation


def main(seeds: int, listens: int) -> None:
    own = factor_graph.plane_covariance
    rows = {}
    for name, carried in (("factor's own", own), ("cross terms reversed", lambda *a, **k: REVERSED @ own(*a, **k) @ REVERSED)):
        factor_graph.plane_covariance = carried
        rows[name] = np.array([run(seed, listens) for seed in range(1, seeds + 1)])
        for seed, (map_rms, ate, shape, rotation) in enumerate(rows[name], start=1):
            print(f"{name:22s} seed {seed:2d}: map RMS {map_rms:.4f} m, ATE {ate:.4f} m, aligned ATE {shape:.4f} m, "
                  f"rotation {1e3 * rotation:+.2f} mrad", flush=True)
    factor_graph.plane_covariance = own
    a, b = rows["factor's own"], rows["cross terms reversed"]
    print(f"start listens {listens}, {seeds} seeds, means: factor's own map {a[:, 0].mean():.4f} m, ATE {a[:, 1].mean():.4f} m, "
          f"aligned {a[:, 2].mean():.4f} m; reversed map {b[:, 0].mean():.4f} m, ATE {b[:, 1].mean():.4f} m, aligned "
          f"{b[:, 2].mean():.4f} m; factor's own better aligned in {int(np.sum(a[:, 2] < b[:, 2]))} of {seeds}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 12, int(sys.argv[2]) if len(sys.argv) > 2 else 0)
