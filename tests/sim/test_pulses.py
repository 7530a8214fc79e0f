"""How an arrival between two samples is drawn: pyroomacoustics' windowed sinc against its own
filter, and against the shift theorem once a transducer chain has filtered it."""

import numpy as np
import pyroomacoustics as pra
import pytest

from evaluation.settings import Scenario
from sim import Pulse, render_rirs
from sim.engines import transducer_band

FS = 44100.0
BAND = (300.0, 8000.0)


@pytest.mark.parametrize("fraction", [-0.5, -0.31, 0.0, 0.17, 0.49])
def test_sinc_pulse_is_pyroomacoustics_fractional_delay(fraction):
    drawn = render_rirs([[100.0 + fraction]], [[1.0]], 300, Pulse.SINC)[0]
    centre = int(np.rint(100.0 + fraction))
    np.testing.assert_allclose(drawn[centre - 40 : centre + 41], pra.utilities.fractional_delay(100.0 + fraction - centre),
                               atol=1e-12)
    assert not np.any(drawn[: centre - 40]) and not np.any(drawn[centre + 41 :])


def _shape_change(pulse: Pulse) -> float:
    """Largest change of the band-passed pulse's shape, relative to its peak, when it arrives
    a fraction of a sample later (shifted back by the shift theorem)."""
    n = 1024
    frequency = np.fft.rfftfreq(n)
    on_sample = transducer_band(render_rirs([[300.0]], [[1.0]], n, pulse), FS, BAND)[0]
    worst = 0.0
    for fraction in (0.13, 0.25, 0.37, 0.5):
        late = transducer_band(render_rirs([[300.0 + fraction]], [[1.0]], n, pulse), FS, BAND)[0]
        back = np.fft.irfft(np.fft.rfft(late) * np.exp(2j * np.pi * frequency * fraction), n)
        worst = max(worst, float(np.max(np.abs(back - on_sample)) / np.max(np.abs(on_sample))))
    return worst


def test_through_a_band_the_sinc_keeps_its_shape_and_peterson_does_not():
    # a physical arrival is the same pulse wherever it falls between samples; Peterson's, kept
    # on 5 samples round it, is not, and a transducer chain's filter shows it
    assert _shape_change(Pulse.SINC) < 2e-3
    assert _shape_change(Pulse.PETERSON) > 0.05


def test_the_built_in_engine_draws_filtered_arrivals_as_sinc_pulses():
    assert Scenario().arrival_pulse is Pulse.PETERSON  # the thesis's model, and the frontend's
    assert Scenario(transducer_band=BAND).arrival_pulse is Pulse.SINC
    assert Scenario(loudspeaker_distortion=0.0).arrival_pulse is Pulse.SINC
    assert Scenario(transducer_band=BAND, pulse="peterson").arrival_pulse is Pulse.PETERSON
    assert Scenario(pulse="sinc").arrival_pulse is Pulse.SINC
