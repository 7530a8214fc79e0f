"""`acoustic-slam reproduce`: every row of Tables 4.1-4.4 and 5.1, thesis mode to the printed
digit, and appendix A's pieces on cases worked by hand."""

import json

import numpy as np
import pytest

from evaluation.cli import main
from evaluation.thesis_mapping import (
    FS,
    THESIS_TABLE_4_1,
    THESIS_TABLE_4_2,
    THESIS_TABLE_5_1,
    TIMESTEPS,
    _Controller,
    compute_error,
    mls_rir,
    rounded_rir,
    true_distances,
)
from evaluation.thesis_tables import calc_error
from frontend.mls import mls

KEYS_4_1 = {"timesteps", "thesis_avg_error_m", "thesis_samples", "thesis_mode_avg_error_m", "thesis_mode_rms_m",
            "thesis_mode_samples", "default_avg_error_m", "default_rms_m", "default_samples"}
KEYS_5_1 = {"timesteps", "thesis_diff_m", "thesis_ratio", "thesis_mode_diff_m", "thesis_mode_ratio", "default_diff_m",
            "default_ratio"}


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--out", str(out)]) == 0
    return out, json.loads((out / "reproduce.json").read_text())


def test_every_table_and_row_is_there(reproduced):
    _, rows = reproduced
    assert set(rows) == {"table_4_1", "table_4_2", "table_4_3", "table_4_4", "table_5_1"}
    for key in ("table_4_1", "table_4_2"):
        assert [row["timesteps"] for row in rows[key]] == list(TIMESTEPS)
        assert all(KEYS_4_1 <= set(row) for row in rows[key])
    assert [row["timesteps"] for row in rows["table_5_1"]] == [*TIMESTEPS, "average"]
    assert all(KEYS_5_1 <= set(row) for row in rows["table_5_1"])
    for key in ("table_4_3", "table_4_4"):
        assert {(row["n"], row["method"]) for row in rows[key]} == {(n, m) for n in (1, 4) for m in ("baseline", "quadratic", "default")}


def test_thesis_mode_gives_tables_4_1_and_4_2_to_every_printed_digit(reproduced):
    _, rows = reproduced
    for key, printed in (("table_4_1", THESIS_TABLE_4_1), ("table_4_2", THESIS_TABLE_4_2)):
        for row in rows[key]:
            error, samples = printed[row["timesteps"]]
            assert (row["thesis_avg_error_m"], row["thesis_samples"]) == (error, samples)
            assert round(row["thesis_mode_avg_error_m"], 4) == error, (key, row)
            assert row["thesis_mode_samples"] == samples, (key, row)
            # the formula is the RMS over sqrt(N); the true RMS is some 5 to 7 cm
            assert row["thesis_mode_unrotated_rms_m"] == pytest.approx(row["thesis_mode_avg_error_m"] * np.sqrt(samples))
            assert 0.04 < row["thesis_mode_rms_m"] < 0.08


def test_thesis_mode_gives_table_5_1_to_every_printed_digit(reproduced):
    _, rows = reproduced
    for row in rows["table_5_1"]:
        diff, ratio = THESIS_TABLE_5_1[row["timesteps"]]
        digits = len(str(diff).split(".")[1])
        assert round(row["thesis_mode_diff_m"], digits) == diff, row
        assert round(row["thesis_mode_ratio"], 3) == ratio, row


def test_default_mode_maps_far_better_than_the_thesis(reproduced):
    _, rows = reproduced
    for key in ("table_4_1", "table_4_2"):
        for row in rows[key]:
            if row["timesteps"] == 1:  # a wall is confirmed from two distinct poses: nothing yet
                assert row["default_samples"] == 0 and row["default_rms_m"] is None
                continue
            assert row["default_samples"] > row["thesis_mode_samples"]
            assert row["default_rms_m"] < 1e-3 * row["thesis_mode_rms_m"]
            assert row["default_avg_error_m"] == pytest.approx(row["default_rms_m"] / np.sqrt(row["default_samples"]))


def test_figure_4_16_decodes_and_is_not_blank(reproduced):
    import matplotlib.image

    out, _ = reproduced
    pixels = matplotlib.image.imread(out / "figure_4_16.png")
    assert pixels.ndim == 3 and np.ptp(pixels) > 0


def test_one_table_and_a_bad_table(tmp_path, capsys):
    assert main(["reproduce", "--table", "4.3", "--out", str(tmp_path / "one")]) == 0
    assert list(json.loads((tmp_path / "one" / "reproduce.json").read_text())) == ["table_4_3"]
    assert main(["reproduce", "--table", "4.9", "--out", str(tmp_path / "bad")]) == 2
    assert "4.9" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_rounded_rir_puts_each_arrival_at_its_rounded_sample():
    microphone, source = np.array([2.0, 3.0, 5.0]), np.array([2.15, 3.0, 5.0])
    h = rounded_rir(microphone, source)
    assert np.argmax(h) == round(0.15 * FS / 343.0) == 19  # 19.29 samples, MATLAB's out(20)
    assert h[19] == 1.0


def test_mls_rir_equals_fcxcorr_over_three_periods():
    """The folded one-period computation against A.4 literally: conv, the first 3N samples,
    circular cross-correlation over 3N, the second period, normalised."""
    rng = np.random.default_rng(4)
    sequence = mls(7)
    h = np.zeros(60)
    h[[3, 17, 41]] = [1.0, 0.4, 0.2]
    h += 0.01 * rng.standard_normal(60)
    periodic = np.tile(sequence, 3)
    response = np.convolve(h, periodic)[: periodic.size]
    literal = np.real(np.fft.ifft(np.fft.fft(response) * np.conj(np.fft.fft(periodic))))[127:254]
    assert np.allclose(mls_rir(h, sequence), literal / np.max(literal), atol=1e-12)


def test_compute_error_compares_unrotated_points():
    """A.7 on a hand-worked case: the robot at (2, 3) heading +y sees the wall x = 0 at 2 m on
    its left, the point (0, 2) in its frame. Unrotated, A.7 pairs it with x = 0 at -2 and
    scores (0 + 2)^2 = 4 m^2; placed with the heading it lies on the wall."""
    point = np.array([[0.0, 2.0]])
    assert compute_error(point, 2.0, 3.0) == pytest.approx(4.0)
    assert true_distances(point, 2.0, 3.0, 90.0) == pytest.approx([0.0])
    # heading +x, the same wall behind at 2 m: both agree it is exact
    assert compute_error(np.array([[-2.0, 0.0]]), 2.0, 3.0) == pytest.approx(0.0)


def test_controller_as_written():
    """A.6: with the right wall at exactly 1 m the P controller pushes along +x at
    0.1 x (1 - 0) = 0.1 m; a wall ahead nearer than 1 m turns the next move by 90 degrees."""
    follow = _Controller()
    follow.update(np.array([[0.0, -1.0]]))
    assert follow.world == pytest.approx((1.1, 1.0, 0.0))
    turn = _Controller()
    turn.update(np.array([[0.0, -1.0], [0.9, 0.0]]))
    assert turn.turn_flag == 1
    assert turn.world == pytest.approx((1.0, 1.1, 90.0))


def test_calc_error_drops_a_missed_peak_and_never_tries_the_last_true_time():
    """B.5 by hand: a missed true arrival is searched past; a peak matching only the last true
    time is not paired (its loop stops before it), yet it still counts in the division."""
    true_times = np.array([10.0, 20.0, 30.0, 40.0])
    assert calc_error(true_times, np.array([10.1, 30.2, 40.1])) == pytest.approx(np.sqrt((0.01 + 0.04 + 0.01) / 3))
    assert calc_error(true_times, np.array([10.1, 40.2])) == pytest.approx(np.sqrt(0.01 / 2))
