"""No choice of `--out` loses a user's file; every run ends whole or with a clean refusal.

Each case runs against every command that writes a directory (the `command` fixture: add a
command there when it arrives), with a real directory holding a file the program did not
write, checked by content afterwards. `record`'s single file has its own cases below and in
tests/evaluation/test_datasets.py.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from evaluation import output
from evaluation.cli import main
from evaluation.output import MANIFEST, STAGING_PREFIX, output_directory, output_file, signals_deferred
from frontend.errors import AcousticSlamError

SMALL = ["--room", "4,3,2.5", "--start", "1,1,1", "--steps", "2"]
PRECIOUS = "a draft a person wrote\n"


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("dataset") / "small.sofa"
    assert main(["record", *SMALL, "--out", str(path)]) == 0
    return str(path)


@pytest.fixture(params=["explore", "evaluate"])
def command(request) -> list[str]:
    """Every command that writes an output directory, with what a quick run takes."""
    if request.param == "evaluate":
        return ["evaluate", request.getfixturevalue("small_dataset")]
    return ["explore", *SMALL]


@pytest.fixture
def explore_command() -> list[str]:
    """For the cases only a simulated run can make (how long, how loud): explore."""
    return ["explore", *SMALL]


@pytest.fixture(autouse=True)
def _keep_pytests_sigterm():
    """The CLI installs its own SIGTERM handler; put pytest's back."""
    handler = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, handler)


def run(command: list[str], out: Path | str, *extra: str) -> int:
    return main([*command, *extra, "--out", str(out)])


def snapshot(directory: Path) -> dict[str, str]:
    """Every file under `directory` (hidden ones too) by content."""
    return {
        str(path.relative_to(directory)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(directory.rglob("*")) if path.is_file()
    }


def no_staging_left(*places: Path) -> bool:
    return not any(p.name.startswith((STAGING_PREFIX, output.PARTIAL_PREFIX)) for place in places for p in place.rglob(".*"))


def one_error_line(capsys, *words: str) -> str:
    # (the progress bar's lines aside: "step/s]", or "s/step]" where a step takes over a second)
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip() and not ("step/s]" in line or "s/step]" in line)]
    assert len(err) == 1, err
    assert "Traceback" not in err[0] and all(word in err[0] for word in words), err[0]
    return err[0]


def test_a_new_directory_is_created_with_its_parents(command, tmp_path):
    out = tmp_path / "a" / "b" / "run"
    assert run(command, out) == 0
    assert (out / "report.json").is_file() and (out / MANIFEST).is_file()
    assert no_staging_left(tmp_path)


def test_an_existing_empty_directory_is_used(command, tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert run(command, out) == 0
    assert (out / "report.json").is_file()
    assert no_staging_left(tmp_path)


def test_a_directory_of_someone_elses_files_is_refused_and_untouched(command, tmp_path, capsys):
    out = tmp_path / "paper"
    out.mkdir()
    (out / "draft.tex").write_text(PRECIOUS)
    before = snapshot(out)
    assert run(command, out) == 2
    one_error_line(capsys, str(out), "not empty", "draft.tex")
    assert snapshot(out) == before
    assert no_staging_left(tmp_path)


def test_the_working_directory_is_refused(command, tmp_path, monkeypatch, capsys):
    (tmp_path / "keep.txt").write_text(PRECIOUS)
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    assert run(command, ".") == 2
    one_error_line(capsys, "not empty")
    assert snapshot(tmp_path) == before


def test_an_earlier_output_is_replaced_and_a_users_file_in_it_survives(command, tmp_path):
    out = tmp_path / "run"
    assert run(command, out) == 0
    (out / "notes.txt").write_text(PRECIOUS)
    first = json.loads((out / "report.json").read_text())
    assert run(command, out, "--seed", "7", "--backend", "factor-graph") == 0
    assert (out / "notes.txt").read_text() == PRECIOUS
    second = json.loads((out / "report.json").read_text())
    assert second["scenario"]["seed"] == 7 and first["scenario"]["seed"] == 0
    # the earlier run's files that this run did not write again were the program's own: gone
    assert not (out / "trajectory_ekf.tum").exists()
    manifest = json.loads((out / MANIFEST).read_text())
    assert "notes.txt" not in manifest["files"] and "report.json" in manifest["files"]
    assert no_staging_left(tmp_path)


def test_a_file_changed_since_the_program_wrote_it_is_not_replaced(command, tmp_path, capsys):
    out = tmp_path / "run"
    assert run(command, out) == 0
    (out / "report.json").write_text(PRECIOUS)
    before = snapshot(out)
    assert run(command, out) == 2
    one_error_line(capsys, "report.json", "changed since")
    assert snapshot(out) == before


def test_a_users_file_in_the_way_of_a_new_result_is_kept(command, tmp_path, capsys):
    out = tmp_path / "run"
    assert run(command, out, "--backend", "factor-graph") == 0
    (out / "trajectory_ekf.tum").write_text(PRECIOUS)  # the next run would write this name
    before = snapshot(out)
    assert run(command, out) == 2
    one_error_line(capsys, "trajectory_ekf.tum", "in the way")
    assert snapshot(out) == before
    assert no_staging_left(tmp_path)


def test_a_symlink_to_someone_elses_directory_is_refused(command, tmp_path, capsys):
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "draft.tex").write_text(PRECIOUS)
    (tmp_path / "link").symlink_to(theirs)
    assert run(command, tmp_path / "link") == 2
    one_error_line(capsys, "not empty")
    assert snapshot(theirs) == {"draft.tex": hashlib.sha256(PRECIOUS.encode()).hexdigest()}


def test_a_listed_file_replaced_by_a_link_to_a_users_file_is_refused(command, tmp_path, capsys):
    out = tmp_path / "run"
    assert run(command, out) == 0
    precious = tmp_path / "thesis.tex"
    precious.write_text(PRECIOUS)
    (out / "map.png").unlink()
    (out / "map.png").symlink_to(precious)
    assert run(command, out) == 2
    one_error_line(capsys, "map.png", "changed since")
    assert precious.read_text() == PRECIOUS and (out / "map.png").is_symlink()


@pytest.mark.parametrize("under", ["file", "file/deeper"])
def test_a_path_under_a_file_is_refused(command, tmp_path, capsys, under):
    (tmp_path / "file").write_text(PRECIOUS)
    assert run(command, tmp_path / under) == 2
    one_error_line(capsys, "file")
    assert (tmp_path / "file").read_text() == PRECIOUS
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def _mount_tmpfs(place: Path, options: str) -> bool:
    place.mkdir()
    if os.geteuid() != 0:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(place)], capture_output=True).returncode == 0


@pytest.fixture
def read_only_directory(tmp_path):
    """A directory nobody can write in: a read-only tmpfs as root (root ignores modes), a
    mode-0555 directory otherwise."""
    place = tmp_path / "read-only"
    if _mount_tmpfs(place, "ro,size=64k"):
        yield place
        subprocess.run(["umount", str(place)], check=True)
    elif os.geteuid() != 0:
        place.chmod(0o555)
        yield place
        place.chmod(0o755)
    else:
        pytest.skip("root without mount: no directory here is read-only")


def test_a_read_only_directory_is_refused(command, read_only_directory, capsys):
    assert run(command, read_only_directory / "run") == 2
    one_error_line(capsys, "cannot write")
    assert list(read_only_directory.iterdir()) == []


def test_a_full_disk_leaves_nothing_behind(command, tmp_path, capsys):
    """A real file system too small for the figures, where one can be mounted."""
    place = tmp_path / "tiny"
    if not _mount_tmpfs(place, "size=24k"):
        pytest.skip("no small file system can be mounted here (the simulated full disk below still runs)")
    try:
        assert run(command, place / "run") == 2
        one_error_line(capsys, "cannot write", "No space left")
        assert list(place.iterdir()) == []
    finally:
        subprocess.run(["umount", str(place)], check=True)


def test_a_full_disk_while_writing_an_earlier_outputs_update_keeps_the_earlier_output(command, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    assert run(command, out) == 0
    (out / "notes.txt").write_text(PRECIOUS)
    before = snapshot(out)
    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    import matplotlib.figure

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    assert run(command, out) == 2
    one_error_line(capsys, "cannot write", "No space left")
    assert snapshot(out) == before
    assert no_staging_left(tmp_path)


@pytest.mark.parametrize("extra", [["--steps", "1"], ["--steps", "2"], ["--steps", "3", "--snr-db", "-30"]])
def test_runs_that_map_nothing_still_report_everything(explore_command, tmp_path, extra):
    out = tmp_path / "run"
    assert run(explore_command, out, *extra) == 0
    report = json.loads((out / "report.json").read_text())
    for scores in report["backends"].values():
        assert {"map_rms_m", "reflector_points", "ate_rmse_m", "wall_offset_rmse_m", "wall_angle_rmse_deg",
                "walls_found", "false_walls", "walls"} <= set(scores)
        if scores["reflector_points"] == 0:
            assert scores["map_rms_m"] is None and scores["wall_offset_rmse_m"] is None
    from matplotlib.image import imread

    for figure in ("map.png", "map_steps.png", "rir.png"):
        pixels = imread(out / figure)
        assert pixels.ndim == 3 and np.ptp(pixels) > 0  # decodes, and is not blank
    import open3d

    header = (out / "map.ply").read_text().split("end_header")[0]
    assert header.startswith("ply\nformat ascii 1.0") and "element vertex" in header
    cloud = open3d.t.io.read_point_cloud(str(out / "map.ply"))
    kinds = cloud.point["kind"].numpy().reshape(-1) if "kind" in cloud.point else np.zeros(0)
    assert int(np.sum(kinds == 0)) == report["backends"]["factor_graph"]["reflector_points"]


def _sigint_as_at_a_terminal() -> None:
    # a test runner started in the background (`cmd &` in a script) ignores SIGINT, and its
    # children inherit that: the run under test gets Ctrl-C's usual meaning back
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(command: list[str], out: Path) -> subprocess.Popen:
    flags = [a for a in command if a not in ("--steps", "2")] + ["--steps", "5000"]
    return subprocess.Popen(
        [sys.executable, "-m", "evaluation.cli", *flags, "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_as_at_a_terminal,
    )


@pytest.mark.parametrize("sent, status, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_an_interrupted_run_leaves_the_earlier_output_intact(explore_command, tmp_path, sent, status, word):
    out = tmp_path / "run"
    assert run(explore_command, out) == 0
    (out / "notes.txt").write_text(PRECIOUS)
    before = snapshot(out)
    process = _start(explore_command, out)
    # wait until the run is under way: the progress bar appears with its first step
    deadline = time.monotonic() + 120
    seen = ""
    while "exploring" not in seen and time.monotonic() < deadline and process.poll() is None:
        seen += os.read(process.stderr.fileno(), 256).decode()
    assert "exploring" in seen, seen
    staging = [p for p in out.iterdir() if p.name.startswith(STAGING_PREFIX)]
    assert staging  # the run writes nowhere but there
    process.send_signal(sent)
    _, err = process.communicate(timeout=60)
    assert process.returncode == status
    lines = [line for line in err.splitlines() if line.strip() and "exploring" not in line]
    assert len(lines) == 1 and word in lines[0] and "Traceback" not in err
    assert snapshot(out) == before
    assert no_staging_left(tmp_path)


def test_an_interrupted_new_run_leaves_nothing(explore_command, tmp_path):
    out = tmp_path / "new" / "run"
    process = _start(explore_command, out)
    seen = ""
    deadline = time.monotonic() + 120
    while "exploring" not in seen and time.monotonic() < deadline and process.poll() is None:
        seen += os.read(process.stderr.fileno(), 256).decode()
    process.send_signal(signal.SIGINT)
    process.communicate(timeout=60)
    assert process.returncode == 130
    assert list(tmp_path.iterdir()) == []


def test_signals_wait_until_finished_files_are_in_place():
    usual = signal.signal(signal.SIGINT, signal.default_int_handler)  # as Python sets it, unless started ignoring it
    try:
        with pytest.raises(KeyboardInterrupt):
            with signals_deferred():
                signal.raise_signal(signal.SIGINT)
                moved = True  # reached: the signal waits for the block's end
        assert moved
    finally:
        signal.signal(signal.SIGINT, usual)


def test_a_failure_inside_the_block_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError):
        with output_directory(out, "test") as staging:
            (staging / "report.json").write_text("{}")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


class TestSingleFileOutputs:
    """`record --out run.sofa`'s rule: a temporary file renamed into place; only a file of
    the program's own kind is replaced."""

    @staticmethod
    def ours(path: Path) -> bool:
        return path.read_text().startswith("OURS")

    def test_a_new_file_appears_whole(self, tmp_path):
        target = tmp_path / "sub" / "run.sofa"
        with output_file(target, self.ours, "SOFA dataset") as partial:
            partial.write_text("OURS 1")
            assert not target.exists()
        assert target.read_text() == "OURS 1"
        assert sorted(p.name for p in target.parent.iterdir()) == ["run.sofa"]

    def test_a_file_of_its_own_kind_is_replaced(self, tmp_path):
        target = tmp_path / "run.sofa"
        target.write_text("OURS 1")
        with output_file(target, self.ours, "SOFA dataset") as partial:
            partial.write_text("OURS 2")
        assert target.read_text() == "OURS 2"

    @pytest.mark.parametrize("existing", ["file", "directory"])
    def test_anything_else_at_the_path_is_refused(self, tmp_path, existing):
        target = tmp_path / "run.sofa"
        if existing == "file":
            target.write_text(PRECIOUS)
        else:
            target.mkdir()
        with pytest.raises(AcousticSlamError, match="run.sofa"):
            with output_file(target, self.ours, "SOFA dataset"):
                pass
        assert target.is_dir() or target.read_text() == PRECIOUS
        assert len(list(tmp_path.iterdir())) == 1

    def test_an_interruption_leaves_the_earlier_file(self, tmp_path):
        target = tmp_path / "run.sofa"
        target.write_text("OURS 1")
        with pytest.raises(KeyboardInterrupt):
            with output_file(target, self.ours, "SOFA dataset") as partial:
                partial.write_text("OURS half")
                raise KeyboardInterrupt
        assert target.read_text() == "OURS 1"
        assert [p.name for p in tmp_path.iterdir()] == ["run.sofa"]

    def test_a_full_disk_is_one_clear_error(self, tmp_path):
        target = tmp_path / "new" / "run.sofa"
        with pytest.raises(AcousticSlamError, match="No space left"):
            with output_file(target, self.ours, "SOFA dataset"):
                raise OSError(28, "No space left on device")
        assert list(tmp_path.iterdir()) == []
