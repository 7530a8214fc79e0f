"""Image sources against pyroomacoustics and against cases worked by hand."""

import numpy as np
import pyroomacoustics as pra
import pytest

from sim import Pulse, ShoeboxRoom, SimulationError, image_sources, room_response

C = 343.0
FS = 44100.0


def random_case(rng: np.random.Generator):
    dims = rng.uniform(2.0, 12.0, size=3)
    source = rng.uniform(0.1, 0.9, size=3) * dims
    mics = rng.uniform(0.1, 0.9, size=(4, 3)) * dims
    return dims, source, mics


@pytest.mark.parametrize("seed", range(8))
def test_positions_and_arrivals_equal_pyroomacoustics(seed):
    rng = np.random.default_rng(seed)
    dims, source, mics = random_case(rng)
    n = 3
    pra_room = pra.ShoeBox(dims, fs=int(FS), max_order=n, materials=pra.Material(0.5))
    pra_room.add_source(source)
    pra_room.add_microphone_array(mics.T)
    pra_room.image_source_model()
    pra_images = pra_room.sources[0].images.T.astype(np.float64)  # stored as float32
    pra_orders = pra_room.sources[0].orders

    ours = image_sources(ShoeboxRoom(dims), source, n)
    within_order = ours.orders <= n  # pra keeps total order <= n; ours is the cube |q| <= n
    positions = ours.positions[within_order]
    assert len(positions) == len(pra_images)

    # Pair every pra image with our nearest one: each must be 1e-5 m away and of equal order.
    gaps = np.linalg.norm(pra_images[:, None, :] - positions[None, :, :], axis=-1)
    nearest = np.argmin(gaps, axis=1)
    assert np.max(gaps[np.arange(len(pra_images)), nearest]) < 1e-5
    assert len(set(nearest.tolist())) == len(pra_images)
    np.testing.assert_array_equal(ours.orders[within_order][nearest], pra_orders)

    response = room_response(ShoeboxRoom(dims), source, mics, fs=FS, c=pra_room.c, n=n)
    pra_delays = np.linalg.norm(mics[:, None, :] - pra_images[None, :, :], axis=-1) * FS / pra_room.c
    ours_delays = response.delays_samples[:, within_order][:, nearest]
    np.testing.assert_allclose(ours_delays, pra_delays, atol=1e-5 * FS / C)


def test_positions_are_float64():
    images = image_sources(ShoeboxRoom([4, 5, 3]), [1.1, 2.2, 1.3], 2)
    assert images.positions.dtype == np.float64
    assert len(images) == 125


def test_first_order_images_and_gains_worked_by_hand():
    room = ShoeboxRoom([4.0, 5.0, 3.0], reflection=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    images = image_sources(room, [1.0, 2.0, 0.5], 1)
    first = images.orders == 1
    expected = {  # wall index -> mirrored source
        0: (-1.0, 2.0, 0.5),
        1: (7.0, 2.0, 0.5),
        2: (1.0, -2.0, 0.5),
        3: (1.0, 8.0, 0.5),
        4: (1.0, 2.0, -0.5),
        5: (1.0, 2.0, 5.5),
    }
    for position, counts, gain in zip(images.positions[first], images.reflections[first], images.gains[first]):
        wall = int(np.argmax(counts))
        np.testing.assert_allclose(position, expected[wall])
        assert gain == pytest.approx(room.reflection[wall])
    direct = images.orders == 0
    np.testing.assert_allclose(images.positions[direct][0], [1.0, 2.0, 0.5])


def test_thesis_figure_2_2_peaks_at_image_distances():
    """4 x 4 x 4 m room, source (3, 2, 2), receiver (2, 2, 2), r = 0.2: the direct sound at 1 m,
    the x-walls' echoes at 3 m and 5 m, the other four first-order echoes at sqrt(17) m; at 5 m
    four second-order paths (one x and one y or z reflection, e.g. via (5, -2, 2)) arrive too."""
    room = ShoeboxRoom([4.0, 4.0, 4.0])
    response = room_response(room, [3, 2, 2], [[2, 2, 2]], fs=FS, c=C, n=1, pulse=Pulse.ROUNDED)
    rir = response.rirs[0]
    summed_gain = {1.0: 1.0, 3.0: 0.2, np.sqrt(17.0): 4 * 0.2, 5.0: 0.2 + 4 * 0.2**2}
    for distance, gain in summed_gain.items():
        sample = int(np.rint(distance * FS / C))
        assert rir[sample] == pytest.approx(gain / distance)
    assert np.count_nonzero(rir) == 7  # the thesis's "9 virtual sources" are 7 arrival times

    smooth = room_response(room, [3, 2, 2], [[2, 2, 2]], fs=FS, c=C, n=1, pulse=Pulse.PETERSON).rirs[0]
    for distance in (1.0, 3.0, 5.0):
        tau = distance * FS / C
        k = int(np.rint(tau))
        window = smooth[k - 2 : k + 3]
        assert k - 2 + int(np.argmax(window)) == k
        # Peterson's pulse, sinc(3/5 (k - tau)), around the arrival
        np.testing.assert_allclose(
            window / window[2], np.sinc(0.6 * (np.arange(k - 2, k + 3) - tau)) / np.sinc(0.6 * (k - tau))
        )


def test_bad_inputs_raise_simulation_errors():
    with pytest.raises(SimulationError, match="positive"):
        ShoeboxRoom([4, 0, 3])
    with pytest.raises(SimulationError, match=r"\(-1, 1\)"):
        ShoeboxRoom([4, 4, 3], reflection=1.0)
    with pytest.raises(SimulationError, match="NaN"):
        ShoeboxRoom([4, np.nan, 3])
    room = ShoeboxRoom([4, 4, 3])
    with pytest.raises(SimulationError, match="n must be"):
        image_sources(room, [1, 1, 1], -1)
    with pytest.raises(SimulationError, match="outside"):
        image_sources(room, [5, 1, 1], 1)
    with pytest.raises(SimulationError, match="microphone 2"):
        room_response(room, [1, 1, 1], [[2, 2, 2], [2, 2, 3.5]], fs=FS, c=C)
    with pytest.raises(SimulationError, match="sample rate"):
        room_response(room, [1, 1, 1], [[2, 2, 2]], fs=0.0, c=C)
