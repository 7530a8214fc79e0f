"""observe_walls end to end: simulated and pyroomacoustics RIRs, hard cases, bad input."""

import numpy as np
import pyroomacoustics as pra
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frontend import observe_recording, observe_walls
from frontend.array import DEFAULT_ARRAY
from frontend.errors import AcousticSlamError
from frontend.grouping import group_consistent
from frontend.images import mirror
from frontend.observe import FoundPeaks, _off_unheard_wall
from frontend.settings import FrontendSettings
from frontend.peaks import RELATIVE_FLOOR
from frontend.mls import deconvolve
from sim import Pose, ShoeboxRoom, record, room_response, transducers
from sim.rir import Pulse, render_rirs
from sim.engines import transducer_band
from sim.image_sources import image_sources
from sim.recording import fold_to_period

from .conftest import FS, MLS15, C, images_in_robot_frame, match, measured_rirs, true_walls


def clean_case(seed: int):
    """A random shoebox room and pose (every transducer >= 0.5 m from every wall) whose
    first-order echoes lie more than 2 samples from every other arrival at every microphone,
    and within a pulse width (4 samples) of none too weak to detect (below the detector's
    floor, 1e-4 of the direct sound), which would bend the fit unseen."""
    rng = np.random.default_rng(seed)
    for _ in range(5000):
        room = ShoeboxRoom(rng.uniform(3.0, 12.0, 3))
        pose = Pose(*rng.uniform(0.7, room.dimensions - 0.7), rng.uniform(-np.pi, np.pi))
        body = transducers(pose)
        if not all(room.contains(p, 0.5) for p in [*body.microphones, body.source]):
            continue
        rirs, response = measured_rirs(room, pose)
        delays = response.delays_samples
        first = np.flatnonzero(response.images.orders == 1)
        gaps = np.abs(delays[:, first, None] - delays[:, None, :])
        gaps[:, np.arange(first.size), first] = np.inf
        amplitude = response.images.gains / response.images.distances_to(body.microphones)
        faint = amplitude < RELATIVE_FLOOR * amplitude.max(axis=1, keepdims=True)
        if np.all(gaps > 2.0) and not np.any((gaps < 4.0) & faint[:, None, :]):
            return room, pose, rirs, response
    raise AssertionError("no clean case found")


def assert_no_invented_walls(observations, response, pose):
    """Every observation the frontend is sure of (confidence 1) belongs to one of the room's
    image sources, within 5 mm or three times its own stated uncertainty."""
    images = images_in_robot_frame(response, pose)
    for observation in observations:
        if observation.first_order_confidence < 1.0:
            continue
        tolerance = max(0.005, 3.0 * np.sqrt(np.trace(observation.covariance)))
        assert np.min(np.linalg.norm(images - observation.virtual_source, axis=1)) < tolerance


@settings(max_examples=12)
@given(seed=st.integers(0, 2**32 - 1))
def test_every_first_order_wall_in_range_is_observed_exactly(seed):
    assert_first_order_walls_observed_exactly(seed)


#: Known defects, from sweeps of random seeds: each must still fail, so a fix shows up here.
#: Sweeps of 2000 seeds found 7 failures (session 2; 4 since fixed, see below) and, with other
#: seeds, 13 at the start of session 3 and 6 after its joint-fit fix (0.3 %; all 6 among the
#: 13). What is left: echoes blended with an arrival about 2 samples away that no fit resolves
#: (normals 0.06 to 0.22 deg off, all flagged blended: confidence 0.3, which the backend does
#: not use); walls missed where another arrival lies 2.04 to 2.14 samples away in some
#: channel (the property asks for more than 2). (Seed 3629566569's two second-order arrivals
#: 0.9 samples apart, whose pieces formed a confident wall 3.4 m from any image source, is
#: now a former failure: that echo was reflected behind a nearer wall.)
BLENDED = "an echo blended with an arrival about 2 samples away: the normal {} deg off (flagged blended)"
MISSED = "a wall missed: another arrival {} samples away in {}"
KNOWN_FAILURES = {
    1231359922: BLENDED.format(0.074),
    3550526692: BLENDED.format(0.055),
    1005295502: BLENDED.format(0.089),
    2624405252: MISSED.format(2.14, "three channels") + "; another echo blended, 0.22 deg off",
    1247011455: MISSED.format(2.05, "one channel"),
    392302268: MISSED.format(2.04, "one channel"),
    2458412219: MISSED.format(2.14, "one channel"),
}


@pytest.mark.parametrize(
    "seed", [pytest.param(seed, marks=pytest.mark.xfail(strict=True, reason=why)) for seed, why in KNOWN_FAILURES.items()]
)
def test_known_failures_still_fail(seed):
    assert_first_order_walls_observed_exactly(seed)


@pytest.mark.parametrize("seed", [751102762, 3754097134, 1909437064, 3629566569])
def test_former_failures_pass(seed):
    """A joint fit of two pulses 2 samples apart that ends with one of them negative: the
    negative one is dropped and the fit redone, which finds both (the first two seeds failed
    so); an echo blended in one channel, now located from the other three (the third, 0.077
    deg off before); two second-order arrivals 0.9 samples apart fitted as three pulses,
    which grouped into a confident wall whose echo was reflected behind a nearer wall (its
    wall point, where the test once looked, only 3 cm behind: within the 5 cm allowed; the
    fourth)."""
    assert_first_order_walls_observed_exactly(seed)


@pytest.mark.parametrize("seed", [3633070342, 3724989711, 3966145724, 3298319671, 1790786748])
def test_a_joint_fit_tries_both_supports_of_a_pulse_near_a_half_sample(seed):
    """Overlapping pulses fitted jointly, one ending near a half-integer: its support (the 5
    samples round its rounded delay) may be the neighbouring one. With the supports following
    the delays only, four seeds bent an echo (normals 0.08 to 0.29 deg off); with them held
    where the separate fits put them only, the fifth lost a wall. The joint fit now tries
    both, and the other support of a pulse near a half-integer, and keeps the least residual."""
    assert_first_order_walls_observed_exactly(seed)


def assert_first_order_walls_observed_exactly(seed):
    room, pose, rirs, response = clean_case(seed)
    observations = observe_walls(rirs, FS)
    normals, offsets = true_walls(room, pose)
    path = np.linalg.norm(images_in_robot_frame(response, pose)[response.images.orders == 1][:, None, :]
                          - transducers(Pose(0, 0, 0, 0)).microphones[None], axis=2).max(axis=1)
    walls_of_first = np.argmax(response.images.reflections[response.images.orders == 1], axis=1)
    for wall, longest in zip(walls_of_first, path):
        if longest > FrontendSettings().max_path_m - 0.1:
            continue
        errors = [(angle, offset) for w, angle, offset in (match(o, normals, offsets) for o in observations)
                  if w == wall and angle < 1.0 and abs(offset) < 0.01]
        assert errors, f"wall {wall} at {offsets[wall]:.2f} m not observed"
        angle, offset = min(errors)
        assert angle <= 0.05 and abs(offset) <= 1e-3
    assert_no_invented_walls(observations, response, pose)


def test_pyroomacoustics_rirs_give_the_same_walls():
    """pyroomacoustics' own fractional delay (a Hann-windowed full-band sinc), its 40-sample
    global delay removed, zero-padded to one MLS-15 period as a measurement would be."""
    dims = np.array([6.0, 5.0, 3.0])
    pose = Pose(2.0, 2.3, 1.4, 0.4)
    body = transducers(pose)
    room = pra.ShoeBox(dims, fs=int(FS), max_order=2, materials=pra.Material(1 - 0.2**2))
    room.add_source(body.source)
    room.add_microphone_array(body.microphones.T)
    room.compute_rir()
    delay = pra.constants.get("frac_delay_length") // 2
    length = min(len(channel[0]) for channel in room.rir) - delay
    rirs = np.zeros((4, 32767))
    rirs[:, :length] = [channel[0][delay : delay + length] for channel in room.rir]
    observations = observe_walls(rirs, FS, c=room.c)
    normals, offsets = true_walls(ShoeboxRoom(dims), pose)
    found = {}
    for observation in observations:
        wall, angle, offset = match(observation, normals, offsets)
        if angle < 1.0 and abs(offset) < 0.01:
            found[wall] = (angle, offset)
    assert sorted(found) == list(range(6))
    for wall, (angle, offset) in found.items():
        assert abs(offset) < 0.005 and angle < 0.5, (wall, angle, offset)


def test_two_equidistant_walls_are_both_resolved_or_neither_reported():
    """The thesis room at (7.44, 7.46, 5): the east and north walls 2.56 and 2.54 m away."""
    room = ShoeboxRoom([10.0, 10.0, 10.0])
    for heading_deg in (0.0, 45.0, 90.0, 200.0):
        pose = Pose(7.44, 7.46, 5.0, np.deg2rad(heading_deg))
        rirs, response = measured_rirs(room, pose)
        observations = observe_walls(rirs, FS)
        normals, offsets = true_walls(room, pose)
        assert_no_invented_walls(observations, response, pose)
        seen = {w: (a, o) for w, a, o in (match(obs, normals, offsets) for obs in observations) if a < 1.0 and abs(o) < 0.01}
        assert (1 in seen) == (3 in seen)
        for wall in (1, 3):
            if wall in seen:
                assert seen[wall][0] < 0.05 and abs(seen[wall][1]) < 1e-3


def _first_order_arrivals(dims, pose):
    """(M, 6) arrival (samples) of each wall's first-order echo at each microphone."""
    body = transducers(pose)
    planes = ShoeboxRoom(dims).planes
    images = body.source[None] - 2.0 * (body.source @ planes[:, :3].T + planes[:, 3])[:, None] * planes[:, :3]
    return np.linalg.norm(body.microphones[:, None] - images[None], axis=2) * FS / C


def _merged_in(channels, walls, rng, draw_pose, apart=(0.0, 1.5)):
    """A random box (4-9 by 4-9 by 2.5-4 m) and pose from `draw_pose(rng, dims)` where the
    echoes of the two `walls` arrive `apart` (by default within 1.5 samples of each other) at
    `channels` microphones and more than 4 apart at the others: those peaks hold both."""
    while True:
        dims = np.array([rng.uniform(4.0, 9.0), rng.uniform(4.0, 9.0), rng.uniform(2.5, 4.0)])
        pose = draw_pose(rng, dims)
        arrivals = _first_order_arrivals(dims, pose)
        gap = np.abs(arrivals[:, walls[0]] - arrivals[:, walls[1]])
        merged = (gap >= apart[0]) & (gap < apart[1])
        if np.sum(merged) == channels and np.all(gap[~merged] > 4.0):
            return dims, pose


def _heard_through_a_band(cases, walls, rng):
    """How many of `walls` are heard usable over the `cases` (dims, pose), in pyroomacoustics'
    image sources (order 3) through a 300-8000 Hz chain at 30 dB, and how many usable
    observations are of no image source up to order 3."""
    from sim.engines import HybridEngine, transducer_band
    from slam.phantoms import explained_as_image

    heard, invented = 0, 0
    for dims, pose in cases:
        body = transducers(pose)
        rirs = HybridEngine(tuple(dims), 0.2, 0.1, rays=0).rirs(body.source, body.microphones, FS, C, None, rng)
        rirs = transducer_band(rirs, FS, (300.0, 8000.0))
        recording = record(fold_to_period(rirs, MLS15.size), MLS15, snr_db=30.0, rng=rng)
        usable = [o for o in observe_recording(recording, MLS15) if o.first_order_confidence >= 0.5]
        normals, offsets = true_walls(ShoeboxRoom(dims), pose)
        matched = [match(o, normals, offsets) for o in usable]
        heard += sum(any(w == wall and a < 5.0 and abs(d) < 0.1 for w, a, d in matched) for wall in walls)
        invented += sum(not (a < 5.0 and abs(d) < 0.1) and not explained_as_image(
            pose.position + pose.rotation @ o.virtual_source, body.source, ShoeboxRoom(dims).planes, 0.1, max_order=3)
            for o, (_, a, d) in zip(usable, matched))
    return heard, invented


def test_two_walls_one_microphone_hears_as_one_peak_are_both_heard():
    """The walls x = 0 and y = 0 within a centimetre as far away: one microphone hears their
    echoes as one peak. The other three put each echo there; the peak, fitted as those two
    pulses, times both (`grouping.MergedCheck`). In ten random cases 18 of the 20 walls are
    heard usable (7 before merged peaks were resolved), and 3 usable observations are of no
    image source up to order 3 (8 before)."""
    def corner(rng, dims):
        distance = rng.uniform(1.0, 2.5)
        return Pose(distance, distance + rng.uniform(-0.01, 0.01), rng.uniform(0.8, dims[2] - 0.8), rng.uniform(-np.pi, np.pi))

    rng = np.random.default_rng(7)
    heard, invented = _heard_through_a_band([_merged_in(1, (0, 2), rng, corner) for _ in range(10)], (0, 2), rng)
    assert heard >= 16
    assert invented <= 4


def test_floor_and_ceiling_three_microphones_hear_as_one_peak_are_both_heard():
    """Floor and ceiling about as far away: three microphones hear their echoes as one peak
    each, the fourth apart. Each shared peak is fitted as the two echoes, and of the ways to
    hand the arrivals to the two, the one whose groups fit the ranges is kept where it is
    clearly the best. In ten random cases 18 of the 20 are heard usable (10 before merged
    peaks were resolved), with 4 usable observations of no image source up to order 3 (8)."""
    def middle(rng, dims):
        return Pose(rng.uniform(1.5, dims[0] - 1.5), rng.uniform(1.5, dims[1] - 1.5), dims[2] / 2 + rng.uniform(-0.05, 0.05),
                    rng.uniform(-np.pi, np.pi))

    rng = np.random.default_rng(3)
    heard, invented = _heard_through_a_band([_merged_in(3, (4, 5), rng, middle) for _ in range(10)], (4, 5), rng)
    assert heard >= 16
    assert invented <= 5


def test_floor_and_ceiling_a_pulse_width_apart_at_three_microphones_are_both_heard():
    """Floor and ceiling 1.5 to 2.75 samples apart at the three base microphones (the robot
    within a centimetre of half height; through 300-8000 Hz a pulse is 1 / B = 2.76 samples
    wide at 44.1 kHz), the fourth apart: each base microphone hears one peak, little stronger
    than either echo, since two band-limited pulses so far apart add up to far less than their
    sum. Where one pulse's fit to such a peak was bent, it is still taken for the two
    (`grouping._shares_peaks_of_two`). In ten random cases all 20 are heard usable, and every
    usable observation is of an image source up to order 3 (18, and 4 of none, while the floors
    held the chain's slow ringing after the merged peak; 2 and 12 while the peak had to be as
    strong as the two together: a robot driving at that height maps neither, and their echoes
    off other walls as walls)."""
    def middle(rng, dims):
        return Pose(rng.uniform(1.5, dims[0] - 1.5), rng.uniform(1.5, dims[1] - 1.5), dims[2] / 2 + rng.uniform(-0.01, 0.01),
                    rng.uniform(-np.pi, np.pi))

    rng = np.random.default_rng(1)
    cases = [_merged_in(3, (4, 5), rng, middle, apart=(1.5, 2.75)) for _ in range(10)]
    heard, invented = _heard_through_a_band(cases, (4, 5), rng)
    assert heard >= 15
    assert invented <= 6


def test_two_echoes_the_other_channels_cannot_tell_apart_are_not_handed_out_by_chance():
    """Seed 7, pose 9 of the hybrid band-limited benchmark, in image sources alone: two walls
    3.69 and 3.77 m away whose echoes the first microphone hears 1.3 samples apart, as one
    peak. Its two resolved arrivals fit the ranges about as well either way round (the other
    three channels place one wall's image 18 samples wide along that microphone), so which is
    which is unknown; handed out by the priors, they were swapped in 4 of these 8 noise draws,
    each wall heard usable and 4.7-5.4 degrees off. Known only to their separation there,
    neither is so heard now (a merged peak two groups share, unresolved, still leaves both
    some 2-2.7 degrees off in 3 of the 8)."""
    from sim.engines import HybridEngine, transducer_band

    dims, pose = np.array([9.49533979, 6.86628541, 3.82608534]), Pose(5.808797932352728, 3.772294938123687, 1.2109552821571299,
                                                                      -1.6368375512392184)
    normals, offsets = true_walls(ShoeboxRoom(dims), pose)
    body = transducers(pose)
    worst = 0.0
    for draw in range(8):
        rng = np.random.default_rng(draw)
        rirs = HybridEngine(tuple(dims), 0.2, 0.1, rays=0).rirs(body.source, body.microphones, FS, C, None, rng)
        recording = record(fold_to_period(transducer_band(rirs, FS, (300.0, 8000.0)), MLS15.size), MLS15, snr_db=30.0, rng=rng)
        for o in observe_recording(recording, MLS15):
            wall, angle, error = match(o, normals, offsets)
            if o.first_order_confidence >= 0.5 and wall in (1, 2) and abs(error) < 0.1:
                worst = max(worst, angle)
    assert worst < 3.5


def test_a_chance_group_gives_up_a_walls_peak_where_it_can_take_a_free_one():
    """Seed 3, pose 29 of the hybrid band-limited benchmark, by hand: the floor's echo is
    peaks (2, 1, 1, 1) of the four channels and the ceiling's (1, 2, 2, 2); the floor's first
    three with the ceiling's fourth fit the ranges as well (chi-square 0.01) and were chosen
    first, so the ceiling's group could not be. The chance group gives up the ceiling's peak
    for the floor's own, and both walls are kept."""
    from frontend.grouping import _with_one_more_where_possible

    index = np.array([[2, 1, 1, 2], [2, 1, 1, 1], [1, 2, 2, 2], [0, 0, 0, 0]])
    candidates = np.array([0, 3, 1, 2])  # in the order tried: the chance group first
    kept = _with_one_more_where_possible(np.array([0, 3]), candidates, index, 3)
    assert sorted(kept.tolist()) == [1, 2, 3]
    # where no free peak is there to take, nothing changes
    assert sorted(_with_one_more_where_possible(np.array([0, 3]), np.array([0, 3, 2]), index, 3).tolist()) == [0, 3]


def test_floor_and_ceiling_at_half_height_are_both_observed():
    room = ShoeboxRoom([10.0, 10.0, 10.0])
    pose = Pose(1.5, 1.5, 5.0, 0.0)
    rirs, _ = measured_rirs(room, pose)
    normals, offsets = true_walls(room, pose)
    walls = {match(o, normals, offsets)[0] for o in observe_walls(rirs, FS) if match(o, normals, offsets)[1] < 0.05}
    assert walls == {0, 1, 2, 3, 4, 5}


def test_speed_of_sound_is_measured_from_the_direct_sound():
    """The room at 30 C (c = 349.5 m/s) heard by a robot that assumes 343 m/s: the ranges are
    1.9 % short, no longer consistent with the array, and the walls are lost or misplaced."""
    room = ShoeboxRoom([8.0, 6.0, 3.0])
    pose = Pose(2.0, 2.5, 1.2, 0.3)
    rirs, _ = measured_rirs(room, pose, c=349.5)
    normals, offsets = true_walls(room, pose)

    def walls_and_worst_error(**kwargs):
        matches = [match(o, normals, offsets) for o in observe_walls(rirs, FS, **kwargs)]
        near = {w: abs(e) for w, a, e in matches if a < 1.0 and abs(e) < 0.3}
        return len(near), max(near.values(), default=np.inf)

    walls, worst = walls_and_worst_error(settings=FrontendSettings(estimate_speed_of_sound=False))
    assert walls < 6 or worst > 0.02
    for measured in (None, True):  # by default where the echoes agree better with it, as here
        walls, worst = walls_and_worst_error(settings=FrontendSettings(estimate_speed_of_sound=measured))
        assert walls == 6 and worst < 1e-3


def test_microphones_off_their_places_do_not_bend_the_speed_of_sound_by_default():
    """Microphones 0.3 mm off bend the direct sound's fit of c by up to 0.5 %, and every wall
    with it; the air is as assumed. By default the measured c is taken only where it differs by
    more than the fit's residual explains: the walls stay where the assumed c puts them, where
    `estimate_speed_of_sound = True` (the fit within 0.02 samples) moves them."""
    from frontend.direct_sound import SPEED_FIT_TOLERANCE_SAMPLES, estimate_speed_of_sound, measure_direct_sound
    from frontend.observe import SPEED_CHECK_FRACTION, impulse_responses

    rng = np.random.default_rng(3)
    bent, errors = 0, {None: [], False: [], True: []}
    for _ in range(6):
        room = ShoeboxRoom(rng.uniform([4.0, 4.0, 2.5], [9.0, 8.0, 3.5]))
        pose = Pose(*rng.uniform([1.2, 1.2, 0.8], room.dimensions - [1.2, 1.2, 0.8]), rng.uniform(-np.pi, np.pi))
        body = transducers(pose)
        microphones = body.microphones + rng.normal(0.0, 3e-4, (4, 3))
        rirs = impulse_responses(record(room_response(room, body.source, microphones, fs=FS, c=C, n=2).rirs, MLS15), MLS15)
        direct = measure_direct_sound(rirs, DEFAULT_ARRAY, FS, C, 441)
        c, _, residual = estimate_speed_of_sound(direct.delays_samples, DEFAULT_ARRAY, FS, with_latency=True)
        bent += residual <= SPEED_FIT_TOLERANCE_SAMPLES and abs(c / C - 1) > SPEED_CHECK_FRACTION
        normals, offsets = true_walls(room, pose)
        for measured in errors:
            matches = [match(o, normals, offsets) for o in observe_walls(rirs, FS, settings=FrontendSettings(
                estimate_speed_of_sound=measured)) if o.first_order_confidence >= 0.5]
            errors[measured].extend(e for _, a, e in matches if a < 5.0 and abs(e) < 0.1)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errors.items()}
    assert bent >= 2  # the poses this is about
    assert rms[None] <= 1.05 * rms[False] and rms[None] < 0.5 * rms[True], rms
    assert len(errors[None]) >= len(errors[False])


@pytest.mark.parametrize("seed", range(4))
def test_a_search_ended_in_a_reverberant_tail_hears_the_near_walls_as_the_whole_search(seed, monkeypatch):
    """Image order 6, reflection 0.9 (random room and pose): the default search ends once a
    channel has `max_peaks` peaks past `full_path_m`, fits far fewer pulses than the search to
    `max_path_m`, and hears the same walls within 3.5 m to a micrometre."""
    import frontend.observe
    from frontend.peaks import find_peaks_per_channel
    from sim.engines import BuiltinEngine

    rng = np.random.default_rng(seed)
    room = rng.uniform([4.0, 4.0, 2.6], [9.0, 9.0, 3.5])
    body = transducers(Pose(*rng.uniform(1.0, room - 1.0), rng.uniform(-np.pi, np.pi)))
    rirs = BuiltinEngine(ShoeboxRoom(room, 0.9), 6).rirs(body.source, body.microphones, FS, C, 8192, rng)
    rirs = rirs + rng.normal(0.0, 1e-4 * np.abs(rirs).max(), rirs.shape)  # about what MLS-15 leaves at 30 dB
    fitted = []

    def counting(*args, **kwargs):
        peaks = find_peaks_per_channel(*args, **kwargs)
        fitted.append(max(len(p) for p in peaks))
        return peaks

    monkeypatch.setattr(frontend.observe, "find_peaks_per_channel", counting)
    heard = [[(o.offset_m, *o.normal) for o in observe_walls(rirs, FS, settings=s) if o.first_order_confidence >= 0.5
              and o.offset_m < 3.5] for s in (FrontendSettings(), FrontendSettings(max_peaks=None))]
    assert 2 * fitted[0] < fitted[1]
    assert len(heard[0]) >= 3
    np.testing.assert_allclose(heard[0], heard[1], atol=1e-6)


def test_thesis_mode_finds_the_near_walls_within_centimetres():
    """Integer peaks, the co-located wall and eq. 3.6's slip: a few cm, as the thesis found."""
    room = ShoeboxRoom([10.0, 10.0, 10.0])
    pose = Pose(1.5, 1.5, 5.0, 0.0)
    rirs, _ = measured_rirs(room, pose)
    observations = observe_walls(rirs, FS, method="thesis")
    normals, offsets = true_walls(room, pose)
    near = [match(o, normals, offsets) for o in observations]
    assert {w for w, a, o in near if a < 5.0} >= {0, 2}
    for wall, angle, offset in near:
        if wall in (0, 2) and angle < 5.0:
            assert abs(offset) < 0.1


@pytest.mark.parametrize(
    "rirs, message",
    [
        (np.full((4, 1000), np.nan), "NaN"),
        (np.zeros((3, 1000)), "expected 4 RIRs"),
        (np.ones((4, 10)), "too short"),
        (np.zeros((4, 1000)), "silent"),
        ("not numbers", "numeric"),
    ],
)
def test_bad_input_raises_the_project_error(rirs, message):
    with pytest.raises(AcousticSlamError, match=message):
        observe_walls(rirs, FS)


def test_bad_parameters_raise_the_project_error():
    rirs = np.ones((4, 1000))
    with pytest.raises(AcousticSlamError, match="sample rate"):
        observe_walls(rirs, 0.0)
    with pytest.raises(AcousticSlamError, match="speed of sound"):
        observe_walls(rirs, FS, c=-1.0)
    with pytest.raises(AcousticSlamError, match="unknown frontend method 'magic'"):
        observe_walls(rirs, FS, method="magic")


def test_noisy_channels_may_differ_more_in_amplitude():
    """At 20 dB recording SNR (thesis room, start pose) the two walls 1.5 m away echo about 13
    to 19 noise sigmas high; amplitude noise alone spreads their four channels by more than a
    fixed 25 %, which used to drop one of the two. Both must be seen, and seen right."""
    room, pose = ShoeboxRoom([10.0, 10.0, 10.0]), Pose(1.5, 1.5, 5.0, 0.0)
    body = transducers(pose)
    response = room_response(room, body.source, body.microphones, fs=FS, c=C, n=2)
    normals, offsets = true_walls(room, pose)
    seen = 0
    for seed in range(10):
        recording = record(response.rirs, MLS15, snr_db=20.0, rng=np.random.default_rng(seed))
        observations = observe_walls(deconvolve(recording, MLS15, rir_samples=8192), FS)
        near = {w for w, angle, offset in (match(o, normals, offsets) for o in observations) if angle < 1.0 and abs(offset) < 0.01}
        seen += {0, 2} <= near  # x = 0 behind, y = 0 to the right
    assert seen >= 9


def test_a_weak_stray_peak_does_not_take_a_true_groups_peaks_as_merged():
    """Peaks from a noisy drive (20 dB, seed 1, step 282, the wall 1.5 m away): near the echo
    the map predicted, channel 1 also shows a stray peak 2.2 samples later and 5 times weaker.
    Read with the other three channels as three merged echoes each, it fitted the ranges as
    well as the true group, and, first by residual, took those peaks: a confident wall 7.5
    degrees off. Groups that read every peak as one echo are now tried first."""
    delays = [np.array([382.299, 384.5]), np.array([382.606]), np.array([391.5]), np.array([372.314])]
    amplitudes = [np.array([0.08062, 0.01508]), np.array([0.05918]), np.array([0.06996]), np.array([0.07166])]
    sigmas = [np.array([0.0697, 0.1952]), np.array([0.0659]), np.array([0.0588]), np.array([0.0732])]
    noise = [np.array([0.007, 0.00368]), np.array([0.00486]), np.array([0.00512]), np.array([0.00654])]
    groups = group_consistent(delays, amplitudes, sigmas, DEFAULT_ARRAY.microphones, FS / C, amplitude_sigmas=noise)
    assert len(groups) == 1
    np.testing.assert_allclose(groups.delays_samples[0], [382.299, 382.606, 391.5, 372.314])


def test_three_echoes_in_one_peak_are_all_resolved():
    """A 3 m high room, the robot at half height and 1.5 m from a wall: the wall, floor and
    ceiling echoes arrive together at the base microphones (one peak holds three). All three
    must be observed exactly; their second-order images at 3 m are then behind them."""
    room, pose = ShoeboxRoom([12.0, 7.0, 3.0]), Pose(4.0, 1.5, 1.5, 0.0)
    rirs, _ = measured_rirs(room, pose)
    observations = observe_walls(rirs, FS)
    normals, offsets = true_walls(room, pose)
    found = {}
    for observation in observations:
        wall, angle, offset = match(observation, normals, offsets)
        if angle < 1.0 and abs(offset) < 0.01:
            found[wall] = (angle, offset)
    for wall in (2, 4, 5):  # y = 0, the floor, the ceiling
        angle, offset = found[wall]
        assert angle <= 0.05 and abs(offset) <= 1e-3
    confident = [o for o in observations if o.first_order_confidence >= 0.5]
    assert not any(abs(o.offset_m - 3.0) < 0.01 and abs(o.normal[2]) > 0.99 for o in confident)


def test_the_thesis_wall_point_covariance_by_monte_carlo():
    """Integer peaks round every range by up to half a sample: the propagated covariance must
    match the scatter of the closed form's wall point under that rounding noise."""
    from frontend.localization import locate_thesis
    from frontend.observe import thesis_wall_point_covariance

    rng = np.random.default_rng(3)
    microphones = transducers(Pose(0.0, 0.0, 0.0, 0.0)).microphones
    edge = float(np.linalg.norm(microphones[0] - microphones[1]))
    image = np.array([2.5, -1.2, 0.4])
    ranges = np.linalg.norm(microphones - image, axis=1)
    sample = C / FS
    noisy = ranges + rng.uniform(-0.5, 0.5, (20000, 4)) * sample
    points = locate_thesis(noisy, edge) / 2.0
    predicted = thesis_wall_point_covariance(ranges, edge, sample**2 / 12.0)
    assert np.linalg.norm(np.cov(points.T) - predicted) < 0.05 * np.linalg.norm(predicted)


def test_the_local_floor_is_the_diffuse_tail_around_an_echo_and_nothing_in_a_sparse_response():
    """A synthetic response: white noise of sigma 1e-3, and from sample 1000 a decaying
    diffuse tail 30 times louder; echoes sit in both parts."""
    from frontend.peaks import local_floor

    rng = np.random.default_rng(2)
    k = np.arange(4000)
    tail = np.where(k >= 1000, 0.03 * np.exp(-(k - 1000) / 4000.0), 0.0)
    rir = rng.normal(0.0, 1e-3, k.size) + tail * rng.normal(size=k.size)
    rir[[500, 520, 1500, 1530]] += 0.5
    floors = local_floor(rir, np.array([500.0, 520.0, 1500.0, 1530.0]))
    assert floors[:2] == pytest.approx(1e-3, rel=0.3)  # the noise: the other echo does not count
    expected = np.hypot(1e-3, 0.03 * np.exp(-500 / 4000.0))
    assert floors[2:] == pytest.approx(expected, rel=0.3)


def test_the_local_floor_is_the_median_of_the_window_around_each_echo_to_the_bit():
    """The medians are found near the last one's where they can be: the same numbers as
    np.median over the window, in dense and sparse runs, at the response's edges, in a
    response of few distinct values (ties) and one that jumps (the guess far off)."""
    from frontend.peaks import LOCAL_GAP, LOCAL_WINDOW, local_floor

    rng = np.random.default_rng(4)
    k = np.arange(3000)
    responses = [rng.normal(size=k.size) * np.exp(-k / 800.0), np.where(k % 7 == 0, 1.0, 0.0),
                 np.where(k < 1500, 1e-3, 1.0) * rng.normal(size=k.size)]
    for rir in responses:
        delays = np.sort(np.concatenate([rng.uniform(0, k.size - 1, 400), rng.uniform(1400, 1600, 200), [0.0, 2999.0]]))
        expected = []
        for at in np.rint(delays).astype(int):
            taps = np.concatenate([np.arange(at - LOCAL_WINDOW, at - LOCAL_GAP), np.arange(at + LOCAL_GAP + 1, at + LOCAL_WINDOW + 1)])
            expected.append(1.4826 * np.median(np.abs(rir[np.clip(taps, 0, k.size - 1)])))
        np.testing.assert_array_equal(local_floor(rir, delays), np.array(expected))


def _usable_images(settings: FrontendSettings, cases: int = 8) -> tuple[int, int]:
    """(usable observations whose image source is of second order, usable observations) over
    random rooms and poses heard to image order 2 (reflection 0.9), no noise."""
    rng = np.random.default_rng(11)
    images, usable = 0, 0
    for _ in range(cases):
        room = ShoeboxRoom(rng.uniform(3.0, 9.0, 3), 0.9)
        pose = Pose(*rng.uniform(0.8, room.dimensions - 0.8), rng.uniform(-np.pi, np.pi))
        rirs, response = measured_rirs(room, pose)
        second = images_in_robot_frame(response, pose)[response.images.orders == 2]
        for observation in observe_walls(rirs, FS, settings=settings):
            if observation.first_order_confidence >= 0.5:
                usable += 1
                images += np.min(np.linalg.norm(second - observation.virtual_source, axis=1)) < 0.01
    return images, usable


def test_echoes_off_two_walls_of_the_same_scan_are_not_taken_for_walls():
    """A corner's echo, its bisector plane through the corner's edge: its image source is the
    loudspeaker mirrored in two walls heard before it, and (the corner right-angled) it was
    reflected on the edge, on a nearer wall. Each test alone keeps it out."""
    images, usable = _usable_images(FrontendSettings())
    by_images, _ = _usable_images(FrontendSettings(front_margin_m=-0.05))
    by_reflection, _ = _usable_images(FrontendSettings(image_tolerance_m=None))
    untested, _ = _usable_images(FrontendSettings(image_tolerance_m=None, front_margin_m=-0.05))
    assert usable >= 30 and images <= 1 and by_images <= 1 and by_reflection <= 1 and untested >= 20


def test_a_right_angled_corners_echo_is_a_phantom_where_one_of_its_walls_gives_no_echo():
    """A room that is not a box: a wall that does not reach the robot's foot on its plane
    gives no first-order echo, but its corner with a wall that does still returns one. That
    image is the loudspeaker mirrored in both walls, its bisector plane passes through the
    corner's edge, and it was reflected on the edge: on the heard wall, nearer."""
    rng = np.random.default_rng(12)
    source, microphones = DEFAULT_ARRAY.source, DEFAULT_ARRAY.microphones
    for _ in range(10):
        heading = rng.uniform(-np.pi, np.pi)
        heard = np.array([np.cos(heading), np.sin(heading), 0.0, rng.uniform(1.0, 3.0)])  # normals towards the robot
        if rng.uniform() < 0.5:  # the other wall another wall, or the floor
            silent = np.array([-np.sin(heading), np.cos(heading), 0.0, rng.uniform(1.0, 3.0)])
        else:
            silent = np.array([0.0, 0.0, 1.0, rng.uniform(0.8, 1.6)])
        images = np.array([source, mirror(source, heard), mirror(mirror(source, heard), silent)])
        distances = np.linalg.norm(microphones[:, None, :] - images[None], axis=2)
        rirs = render_rirs(distances * FS / C, np.array([1.0, 0.9, 0.81]) / distances, 8192)
        for margin, corner_usable in ((FrontendSettings().front_margin_m, False), (-0.05, True)):
            observations = observe_walls(rirs, FS, settings=FrontendSettings(front_margin_m=margin))
            assert len(observations) == 2
            wall, corner = observations
            assert np.linalg.norm(wall.virtual_source - images[1]) < 1e-3 and wall.first_order_confidence == 1.0
            assert np.linalg.norm(corner.virtual_source - images[2]) < 1e-3
            assert (corner.first_order_confidence >= 0.5) == corner_usable


def _peaks_at(images: list[np.ndarray], drop_channel: int | None = None) -> FoundPeaks:
    """Every microphone hears each image's echo at its exact arrival, strength 1, except
    `drop_channel`, which hears none."""
    arrivals = np.linalg.norm(DEFAULT_ARRAY.microphones[:, None, :] - np.array(images)[None], axis=2) * FS / C
    delays = [row if ch != drop_channel else np.zeros(0) for ch, row in enumerate(arrivals)]
    return FoundPeaks(delays, [np.ones(d.size) for d in delays], DEFAULT_ARRAY.microphones, FS / C)


@pytest.mark.parametrize("a_first", [True, False])
def test_an_echo_off_a_heard_wall_and_an_unheard_one_whose_echo_the_response_holds_is_a_phantom(a_first):
    rng = np.random.default_rng(5)
    source = DEFAULT_ARRAY.source
    tried = 0
    for _ in range(40):
        a, b, c = (np.append(n / np.linalg.norm(n), rng.uniform(1.0, 3.0)) for n in rng.normal(size=(3, 3)))
        image = mirror(mirror(source, a), b) if a_first else mirror(mirror(source, b), a)
        path = float(np.linalg.norm(image - source))
        if np.linalg.norm(mirror(source, b) - source) > path - 0.2:
            continue  # the partner's own echo must come first
        tried += 1
        walls = a[None, :]
        heard = lambda found: _off_unheard_wall(image, source, walls, path, 1.0, 0.1, found)  # noqa: E731
        assert heard(_peaks_at([mirror(source, a), mirror(source, b)]))
        assert not heard(_peaks_at([mirror(source, a), mirror(source, b)], drop_channel=int(rng.integers(4))))
        assert not heard(_peaks_at([mirror(source, a), mirror(source, c)]))
        # a wall's own first-order echo is no phantom, whatever else the response holds
        own = mirror(source, c)
        assert not _off_unheard_wall(own, source, walls, float(np.linalg.norm(own - source)), 1.0, 0.1,
                                     _peaks_at([mirror(source, a), mirror(source, b)]))
    assert tried >= 10


def test_a_walls_angle_sigma_is_its_points_spread_across_the_normal_over_the_distance():
    from frontend.observe import angle_sigmas_deg

    normal = np.array([[0.6, 0.0, 0.8]])
    isotropic = np.eye(3)[None] * 1e-6  # 1 mm either way
    along = 4e-6 * normal[:, :, None] * normal[:, None, :]  # 2 mm along the normal only
    assert angle_sigmas_deg(normal, np.array([2.0]), isotropic)[0] == pytest.approx(np.degrees(np.sqrt(2e-6) / 2.0))
    assert angle_sigmas_deg(normal, np.array([2.0]), along)[0] == pytest.approx(0.0, abs=1e-9)


def _one_echo(source: np.ndarray, error_samples: np.ndarray | None = None):
    """One echo's arrival at every microphone from a point source (robot frame), one peak a
    channel, with timing errors (samples) if given."""
    delays = np.linalg.norm(DEFAULT_ARRAY.microphones - source, axis=1) * FS / C
    delays = delays + (0.0 if error_samples is None else error_samples)
    amplitude = 1.0 / delays
    return [np.array([d]) for d in delays], [np.array([a]) for a in amplitude], [np.array([0.02])] * 4


def test_a_group_with_one_bent_peak_is_located_from_the_other_three():
    # one channel pulled 0.6 samples by an arrival its fit did not resolve (sigma 0.3 said)
    source = np.array([2.0, 1.0, -0.5])
    delays, amplitudes, sigmas = _one_echo(source, np.array([0.0, 0.0, 0.6, 0.0]))
    sigmas[2] = np.array([0.3])
    located = lambda bent: group_consistent(delays, amplitudes, sigmas, DEFAULT_ARRAY.microphones, FS / C,  # noqa: E731
                                            bent=[np.array([b]) for b in bent]).located
    unaware, aware = located([False] * 4), located([False, False, True, False])
    assert np.linalg.norm(aware.positions[0] - source) < 0.2 * np.linalg.norm(unaware.positions[0] - source)
    assert np.trace(aware.covariances[0]) > np.trace(unaware.covariances[0])


@pytest.mark.parametrize("seed", range(6))
def test_the_candidate_combinations_are_those_the_definition_gives(seed):
    """`_feasible_combinations` against its definition written out by brute force: for every
    peak of channel 0, the nearest MAX_CANDIDATES peaks of each other channel that the array's
    size allows against it, every combination of those whose every pair the size allows.
    Dense unsorted channels, as a reverberant tail gives, with ties left out by continuous
    draws."""
    import itertools

    from frontend.grouping import MAX_CANDIDATES, _feasible_combinations

    rng = np.random.default_rng(seed)
    counts = rng.integers(40, 100, 4)
    delays = np.zeros((4, counts.max()))
    for ch in range(4):
        delays[ch, : counts[ch]] = rng.uniform(100.0, 600.0, counts[ch])
    spacing = np.linalg.norm(DEFAULT_ARRAY.microphones[:, None] - DEFAULT_ARRAY.microphones[None], axis=-1) * FS / C
    allowed = lambda i, a, j, b: abs(delays[i, a] - delays[j, b]) <= spacing[i, j] + 1.0  # noqa: E731
    expected = []
    for anchor in range(counts[0]):
        options = [[anchor]]
        for ch in range(1, 4):
            nearest = sorted(range(counts[ch]), key=lambda k: abs(delays[ch, k] - delays[0, anchor]))[:MAX_CANDIDATES]
            options.append([k for k in nearest if allowed(0, anchor, ch, k)])
        expected += [row for row in itertools.product(*options)
                     if all(allowed(i, row[i], j, row[j]) for i in range(4) for j in range(i))]
    found = _feasible_combinations(delays, counts.astype(np.int64), np.ascontiguousarray(spacing), MAX_CANDIDATES)
    assert len(expected) > 50
    assert sorted(map(tuple, found.tolist())) == sorted(expected)


def _usable_walls_through_the_band(dims, start, rng):
    """The usable observations (first-order confidence >= 0.5) of a pose in a shoebox, image
    sources to order 3 (reflection 0.894) through 300-8000 Hz with little noise: (wall, angle
    off in degrees) each, wall -1 where it matches none."""
    room, pose = ShoeboxRoom(np.array(dims), np.sqrt(0.8)), Pose(*start)
    body = transducers(pose, DEFAULT_ARRAY)
    images = image_sources(room, body.source, 3)
    keep = images.orders <= 3
    paths = images.distances_to(body.microphones)[:, keep]
    rirs = transducer_band(render_rirs(paths * FS / C + 40.0, images.gains[keep][None, :] / paths, 8192, Pulse.SINC), FS,
                           (300.0, 8000.0))
    rirs = rirs + 1e-4 * rirs.max() * rng.normal(size=rirs.shape)
    normals, offsets = room.planes[:, :3] @ pose.rotation, room.planes[:, :3] @ pose.position + room.planes[:, 3]
    usable = []
    for o in observe_walls(rirs, FS):
        angles = np.degrees(np.arccos(np.clip(normals @ o.normal, -1.0, 1.0)))
        w = int(np.argmin(angles))
        if o.first_order_confidence >= 0.5:
            usable.append((w if angles[w] < 5.0 and abs(o.offset_m - offsets[w]) < 0.1 else -1, angles[w]))
    return usable


def test_an_echo_two_channels_hear_merged_with_another_is_not_trusted():
    """Two drawn rooms and poses (`bench_real_rooms.py`'s seeds 2 and 3) where another echo,
    nearly as strong, arrives within a pulse width of a wall's in two channels. Each of those
    two channels hears one peak lifted above the others' strength, fitted between the two
    arrivals; no three channels then fix the source, and the wall was heard usable 4.5 and 1.8
    deg off. It is now as uncertain as a bent one (first-order confidence 0.3); the other walls
    stay usable."""
    cases = [((4.271, 8.167, 2.951), (1.128, 5.66, 1.456, -1.777), 1), ((9.45, 6.94, 3.921), (7.274, 4.676, 1.62, -1.547), 2)]
    rng = np.random.default_rng(0)
    for dims, start, wall in cases:
        usable = _usable_walls_through_the_band(dims, start, rng)
        assert not any(w == wall and angle > 1.0 for w, angle in usable)
        assert len({w for w, angle in usable if angle < 0.5}) >= 3


@pytest.mark.parametrize("dims, start", [
    ((6.022, 6.004, 2.947), (1.956, 4.202, 1.069, -0.592)),
    ((4.427, 7.08, 3.464), (1.477, 3.991, 1.853, -0.307)),
    ((5.549, 5.735, 3.667), (3.589, 2.586, 1.336, -0.264)),
    ((6.394, 5.448, 2.99), (1.761, 2.295, 1.623, 2.533)),
])
def test_an_echo_one_channel_hears_merged_is_trusted_only_where_the_other_three_fix_it(dims, start):
    """Four of 60 poses drawn at random in random shoeboxes where one channel hears a wall's
    echo merged with another arrival (its peak lifted above the others' strength, fitted
    between the two). The grouping then locates the source from the other three channels,
    which leave no check on each other: the wall was heard usable 2.4 and 2.9 deg off, or
    matching no wall at all. A merged channel now counts as a bent one: the wall keeps its
    confidence only where the other three fix its direction within `bent_angle_sigma_deg`."""
    usable = _usable_walls_through_the_band(dims, start, np.random.default_rng(0))
    assert all(w >= 0 and angle < 1.0 for w, angle in usable)
    assert len({w for w, angle in usable if angle < 0.5}) >= 4
