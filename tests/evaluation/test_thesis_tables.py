"""Tables 4.3 and 4.4: thesis mode gives the thesis's eight printed figures to every digit."""

import numpy as np
import pytest

from evaluation.thesis_tables import calc_error, table_4_3, table_4_4, thesis_peak_list


@pytest.fixture(scope="module")
def rows():
    return table_4_3() + table_4_4()


def test_thesis_mode_reproduces_all_eight_figures(rows):
    thesis_rows = [row for row in rows if row["method"] != "default"]
    assert len(thesis_rows) == 8
    for row in thesis_rows:
        assert round(row["ours_samples"], 4) == row["thesis_samples"], row


def test_default_estimator_meets_its_targets():
    """<= 0.005 samples RMS on the ideal RIR, <= 0.01 on MLS-15, scoring at least as many
    peaks as the thesis's quadratic at the same detection level."""
    for table, target in ((table_4_3(), 0.005), (table_4_4(), 0.01)):
        for n in (1, 4):
            by_method = {row["method"]: row for row in table if row["n"] == n}
            assert by_method["default"]["thesis_samples"] is None
            assert by_method["default"]["ours_samples"] <= target
            assert by_method["default"]["peaks_scored"] >= by_method["quadratic"]["peaks_scored"]


def test_thesis_virtual_sources_are_7_and_75_arrival_times():
    assert thesis_peak_list(1)[1].size == 7
    assert thesis_peak_list(4)[1].size == 75


def test_calc_error_pairs_sequentially_and_divides_by_peaks_found():
    true_times = np.array([10.0, 20.0, 30.0, 40.0])
    # one spurious peak at 25: skipped past (and j advanced); RMS over the 4 peaks given
    peaks = np.array([10.1, 20.2, 25.0, 40.3])
    assert calc_error(true_times, peaks) == pytest.approx(np.sqrt((0.01 + 0.04 + 0.09) / 4))
