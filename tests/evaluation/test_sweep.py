"""Sweeps on Dask: the same reports on any cluster, results as they come, resumable, bad input
refused with one line."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from evaluation.cli import main
from evaluation.settings import Settings
from evaluation.sweep import SweepGrid, plan_tasks, random_room

QUICK = ["--steps", "26", "--excitation", "ideal"]  # 20 listens at the start, then 6 moves


def reports(out) -> dict[int, dict]:
    """Each task's report less what depends on the machine (timings)."""
    lines = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    by_id = {}
    for line in lines:
        report = dict(line["report"])
        report.pop("timing_ms"), report.pop("wall_time_s")
        by_id[line["task"]["id"]] = report
    assert len(by_id) == len(lines)  # every task once
    return by_id


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """A two-worker sweep, run while something else holds Dask's usual dashboard port 8787 (a
    user's own cluster or notebook): the sweep's cluster takes any free port, warning nothing."""
    out = tmp_path_factory.mktemp("sweeps") / "local"
    with socket.socket() as holder:
        holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            holder.bind(("0.0.0.0", 8787))
            holder.listen()
        except OSError:
            pass  # held already
        assert main(["sweep", "--rooms", "2", "--seeds", "1", "--snr-db", "none,30", *QUICK, "--workers", "2",
                     "--out", str(out)]) == 0
    return out


def test_a_sweep_writes_a_line_per_task_and_a_summary(local_run):
    by_id = reports(local_run)
    assert sorted(by_id) == [0, 1, 2, 3]
    summary = json.loads((local_run / "summary.json").read_text())
    assert summary["tasks"] == 4 and summary["failed"] == 0
    assert len(summary["grid_points"]) == 2
    point = next(iter(summary["grid_points"].values()))
    assert {"median", "p90", "n"} <= set(point["factor_graph.map_rms_m"]) and point["factor_graph.map_rms_m"]["n"] == 2
    assert point["factor_graph.aligned.ate_rmse_m"]["median"] <= point["factor_graph.ate_rmse_m"]["median"] + 1e-12
    from matplotlib.image import imread

    assert imread(local_run / "summary.png").std() > 0


def test_random_rooms_keep_their_bounds():
    import numpy as np

    rng = np.random.default_rng(5)
    for _ in range(200):
        room = random_room(rng)
        assert all(3.0 <= side <= 15.0 for side in room["room"][:2]) and 2.5 <= room["room"][2] <= 10.0
        assert all(1.0 - 1e-3 <= s <= r - 1.0 + 1e-3 for s, r in zip(room["start"], room["room"]))


def test_the_same_sweep_on_one_worker_gives_the_same_reports(local_run, tmp_path):
    out = tmp_path / "one"
    assert main(["sweep", "--rooms", "2", "--seeds", "1", "--snr-db", "none,30", *QUICK, "--workers", "1",
                 "--out", str(out)]) == 0
    assert reports(out) == reports(local_run)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_a_running_scheduler_with_two_workers_gives_the_same_reports(local_run, tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                  "--port", str(port), "--dashboard-address", ":0"], **quiet)
    workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                 "--nworkers", "1", "--dashboard-address", ":0"], **quiet) for _ in range(2)]
    try:
        out = tmp_path / "cluster"
        assert main(["sweep", "--rooms", "2", "--seeds", "1", "--snr-db", "none,30", *QUICK, "--scheduler", address,
                     "--out", str(out)]) == 0
        assert reports(out) == reports(local_run)
    finally:
        for process in [*workers, scheduler]:
            process.terminate()
        for process in [*workers, scheduler]:
            process.wait(timeout=30)


def test_a_killed_sweep_resumes_and_runs_every_task_once(tmp_path):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "evaluation.cli", "sweep", "--rooms", "3", "--seeds", "2", "--steps", "40",
               "--excitation", "ideal", "--workers", "1", "--out", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    results = out / "results.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and not (results.exists() and results.read_text().count("\n") >= 2):
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=30)
    done_before = results.read_text().count("\n")
    assert 2 <= done_before < 6
    with results.open("a") as stream:  # what a kill in the middle of a write would leave
        stream.write('{"task": {"id": 5, "place"')
    assert main(command[3:]) == 0
    by_id = reports(out)
    assert sorted(by_id) == list(range(6))


def test_a_failing_task_is_recorded_and_the_sweep_goes_on(tmp_path):
    from tests.evaluation.test_datasets import foreign_file

    good, bad = tmp_path / "good.sofa", tmp_path / "bad.sofa"
    foreign_file(good, measurements=8)
    bad.write_bytes(good.read_bytes()[:5000])
    out = tmp_path / "sweep"
    assert main(["sweep", "--datasets", str(good), str(bad), "--odometry-noise", "0.01,1", "--backend", "factor-graph",
                 "--workers", "1", "--out", str(out)]) == 0
    lines = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(lines) == 2
    failed = [line for line in lines if "error" in line]
    assert len(failed) == 1 and "bad.sofa" in failed[0]["error"] and "truncated or corrupt" in failed[0]["error"]
    assert json.loads((out / "summary.json").read_text())["failed"] == 1


@pytest.mark.parametrize(
    "arguments, words",
    [
        (["--rooms", "0"], "grid is empty"),
        (["--rooms", "1", "--set", "association.confirmationz=2,3"], "--set association.confirmationz: no such setting"),
        (["--rooms", "1", "--set", "association.confirmations=0"], "association.confirmations"),
        (["--rooms", "1", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
    ],
)
def test_bad_input_is_one_line_and_exit_status_2(tmp_path, capsys, arguments, words):
    out = tmp_path / "never"
    assert main(["sweep", *arguments, *QUICK, "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and words in err[0] and "Traceback" not in err[0], err


def test_an_out_holding_another_sweep_is_refused(local_run, capsys):
    assert main(["sweep", "--rooms", "3", *QUICK, "--out", str(local_run)]) == 2
    assert "holds another sweep's results" in capsys.readouterr().err


def test_a_task_is_plain_data():
    tasks = plan_tasks(Settings(), SweepGrid(1, 2, (None, 20.0), ((0.0, 0.0),), (("frontend.detection_sigmas", (5.0, 6.0)),)), 3)
    assert len(tasks) == 8
    json.dumps(tasks)  # plain data: it pickles and serialises
    # the same noise draw at every grid point of a room and draw number: paired comparisons
    seeds = {(t["draw"], t["settings"]["scenario"]["seed"]) for t in tasks}
    assert len(seeds) == 2
