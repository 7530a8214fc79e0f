"""Association (phantoms rejected, floor and ceiling told apart) and the planner's safety."""

import dataclasses
import itertools

import gtsam
import numpy as np
import pyroomacoustics as pra
import pytest

from frontend import mls
from frontend.array import DEFAULT_ARRAY
from evaluation.ideal_hearing import drive_with_ideal_ears
from evaluation.scoring import perimeter_coverage
from evaluation.simulated_world import SimulatedWorld
from sim import OdometryNoise, PolygonRoom, Pose, ShoeboxRoom
from slam.gating import LANDMARK_SIGMAS, gate_distances
from slam.phantoms import explained_as_image, mirror
from slam.factor_graph import FactorGraphBackend
from slam.geometry import PlanarMotion, plane_covariance, plane_from_wall_point
from slam.loop import heard_walls, run_online
from slam.planner import THESIS_TEXT, plan


def _gate(world_plane, pose: gtsam.Pose3, pose_covariance, wall_point, covariance):
    return gate_distances(
        np.atleast_2d(world_plane), pose.rotation().matrix(), pose.translation(), pose_covariance,
        np.atleast_2d(wall_point), covariance[None],
    )[0, 0]


def test_opposite_planes_never_match():
    """Unit3's error vanishes for opposite normals; the floor must not join the ceiling."""
    floor_seen = plane_from_wall_point(np.array([0.0, 0.0, -5.0]))
    ceiling_seen = plane_from_wall_point(np.array([0.0, 0.0, 5.0]))
    assert np.linalg.norm(floor_seen.errorVector(ceiling_seen)) < 1e-9
    origin, still = gtsam.Pose3(), np.eye(6) * 1e-8
    floor = floor_seen.planeCoefficients()
    assert _gate(floor, origin, still, np.array([0.0, 0.0, 5.0]), np.eye(3) * 1e-4) == np.inf
    assert _gate(floor, origin, still, np.array([0.0, 0.0, -5.0]), np.eye(3) * 1e-4) == pytest.approx(0.0)


def test_pose_uncertainty_widens_the_gate():
    """A wall 3 m ahead seen 0.1 m nearer: far outside the gate for a sure pose, inside it
    for a pose known to 0.1 m."""
    wall = plane_from_wall_point(np.array([3.0, 0.0, 0.0])).planeCoefficients()
    seen, measurement = np.array([2.9, 0.0, 0.0]), np.diag([1e-6, 1e-6, 1e-6])
    sure = _gate(wall, gtsam.Pose3(), np.eye(6) * 1e-10, seen, measurement)
    unsure = _gate(wall, gtsam.Pose3(), np.diag([1e-4] * 3 + [1e-2] * 3), seen, measurement)
    assert sure > 16.3 > unsure


def test_the_gate_agrees_with_gtsams_plane_error_to_first_order():
    """The gate on wall points against the same test made with GTSAM's own plane algebra:
    OrientedPlane3.transform and errorVector with their Jacobians, the observation's
    covariance carried into that error's convention (small errors: first order)."""
    rng = np.random.default_rng(8)
    for trial in range(20):
        pose = gtsam.Pose3(gtsam.Rot3.Yaw(rng.uniform(-3, 3)), rng.uniform(0, 5, 3))
        normal = rng.normal(size=3)
        normal /= np.linalg.norm(normal)
        world = gtsam.OrientedPlane3(gtsam.Unit3(normal), float(-normal @ pose.translation() + rng.uniform(1, 6)))
        seen = world.transform(pose)
        true_point = -seen.distance() * seen.normal().point3()
        a = rng.normal(size=(3, 3)) * 3e-3
        point_covariance = a @ a.T + np.eye(3) * 1e-6
        b = rng.normal(size=(6, 6)) * 3e-3
        pose_covariance = b @ b.T + np.eye(6) * 1e-8
        wall_point = true_point + rng.multivariate_normal(np.zeros(3), point_covariance)
        ours = gate_distances(
            world.planeCoefficients()[None], pose.rotation().matrix(), pose.translation(), pose_covariance,
            wall_point[None], point_covariance[None],
        )[0, 0]
        measured = plane_from_wall_point(wall_point)
        d_pose = np.zeros((3, 6), order="F")
        predicted = world.transform(pose, np.zeros((3, 3), order="F"), d_pose)
        d_error = np.zeros((3, 3), order="F")
        error = predicted.errorVector(measured, d_error, np.zeros((3, 3), order="F"))
        jacobian = d_error @ d_pose
        total = (
            plane_covariance(wall_point, point_covariance) + jacobian @ pose_covariance @ jacobian.T
            + np.diag(np.array([LANDMARK_SIGMAS[0], LANDMARK_SIGMAS[0], LANDMARK_SIGMAS[1]]) ** 2)
        )
        reference = error @ np.linalg.solve(total, error)
        assert ours == pytest.approx(reference, rel=0.05, abs=0.05)


def test_the_gate_carries_the_pose_in_through_the_numerical_jacobian():
    """The gate's distance for a wall point moved as a pose error would move it, the pose's
    covariance alone spreading the prediction: the same as with the Jacobian taken numerically
    through GTSAM's retraction of the pose (central differences)."""
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 1.1), np.array([1.0, 2.0, 0.5]))
    world = gtsam.OrientedPlane3(gtsam.Unit3(np.array([0.3, -0.9, 0.3])), 4.0)

    def wall_point(p):
        seen = world.transform(p)
        return -seen.distance() * seen.normal().point3()

    numeric = np.column_stack([
        (wall_point(pose.retract(e * 1e-6)) - wall_point(pose.retract(-e * 1e-6))) / 2e-6 for e in np.eye(6)
    ])
    rng = np.random.default_rng(3)
    b = rng.normal(size=(6, 6)) * 1e-2
    pose_covariance = b @ b.T + np.eye(6) * 1e-6
    for _ in range(5):
        moved = numeric @ rng.normal(size=6) * 1e-3
        ours = gate_distances(
            world.planeCoefficients()[None], pose.rotation().matrix(), pose.translation(), pose_covariance,
            (wall_point(pose) + moved)[None], np.eye(3)[None] * 1e-14, landmark_sigmas=(0.0, 0.0),
        )[0, 0]
        reference = moved @ np.linalg.solve(numeric @ pose_covariance @ numeric.T + np.eye(3) * 1e-14, moved)
        assert ours == pytest.approx(reference, rel=1e-4)


def test_a_corner_echo_is_explained_by_its_two_walls():
    source = np.array([1.65, 1.5, 5.0])
    west, south = np.array([1.0, 0, 0, 0]), np.array([0, 1.0, 0, 0])
    corner_image = mirror(mirror(source, west), south)
    assert explained_as_image(corner_image, source, [west, south])
    assert not explained_as_image(mirror(source, west), source, [west, south])


def test_a_third_order_echo_is_explained_by_its_three_planes():
    """Wall, ceiling, floor: heard in a small room, and its phantom plane stays put as the
    robot drives along the wall."""
    source = np.array([1.15, 1.0, 1.5])
    north, ceiling, floor = np.array([0, -1.0, 0, 4.0]), np.array([0, 0, -1.0, 3.0]), np.array([0, 0, 1.0, 0])
    image = mirror(mirror(mirror(source, north), ceiling), floor)
    planes = [north, ceiling, floor]
    assert explained_as_image(image, source, planes, max_order=3)
    assert not explained_as_image(image, source, planes, max_order=2)
    assert not explained_as_image(mirror(source, north), source, planes, max_order=3)


def test_every_image_pyroomacoustics_hears_in_a_sharp_corner_is_explained_and_no_wall_echo_is():
    """A pentagon with a 60-degree corner, ten random sources and microphones near it:
    pyroomacoustics' image-source model (its own enumeration and visibility tests) gives the
    images heard up to order 3. The room's planes explain every one of order 2 or 3, those
    only a chain that comes back to a wall of the corner makes (A B A, one mirror: B mirrored
    in A; a phantom confirmed in a random pentagon) among them, and no first-order one. Only
    the echoes between two parallel planes, A B A (floor, ceiling, floor), are left to the
    tests of planes behind a nearer one: their plane lies behind A."""
    corners = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 2.0], [4.0, 2.0 * np.sqrt(3.0)], [2.0, 2.0 * np.sqrt(3.0)]])
    planes = PolygonRoom(corners, 3.0).planes
    distinct = [c for order in (2, 3) for c in itertools.permutations(range(len(planes)), order)]
    parallel = [(a, b, a) for a, b in itertools.permutations(range(len(planes)), 2) if abs(planes[a, :3] @ planes[b, :3]) > 0.99]
    rng = np.random.default_rng(11)
    first, higher, coming_back, between_parallels = 0, 0, 0, 0
    for _ in range(10):
        source, microphone = np.zeros(3), np.zeros(3)
        while not (np.all(planes @ np.append(source, 1.0) > 0.1) and np.all(planes @ np.append(microphone, 1.0) > 0.1)):
            source = np.append(rng.uniform([0.3, 0.1], [3.0, 2.0]), rng.uniform(0.5, 2.5))
            microphone = source + rng.normal(0.0, [0.3, 0.3, 0.2])
        for image, order in zip(*_images_heard(corners, 3.0, source, microphone, 3)):
            explained = bool(explained_as_image(image, source, planes, 0.05, max_order=3))
            ends_at = lambda chains: any(np.linalg.norm(_mirrored(source, planes[list(c)]) - image) < 0.05 for c in chains)  # noqa: E731
            if order == 1:
                first += 1
                assert not explained
            elif order > 1 and not ends_at(distinct) and ends_at(parallel):
                between_parallels += 1
            elif order > 1:  # (order 0 is the loudspeaker itself)
                higher += 1
                assert explained
                coming_back += not ends_at(distinct)
    assert first >= 40 and higher >= 300 and coming_back >= 20 and between_parallels >= 10


def test_no_wall_echo_pyroomacoustics_hears_in_an_l_shaped_room_is_explained_by_its_other_walls():
    """The L-shaped room's walls x = 0, 4 and 8 m: the last is the first mirrored in the
    second, so the chain off the 4 m wall, the 0 m wall and the 4 m wall again ends where the
    8 m wall's own echo does (a path the room does not allow). Twenty random sources and
    microphones: of the first-order images pyroomacoustics hears, the other planes explain
    only those that a chain of distinct planes also ends at (a source within 5 cm of x = 4,
    say), none by a chain that comes back to a plane."""
    corners = np.array([[0.0, 0.0], [8.0, 0.0], [8.0, 4.0], [4.0, 4.0], [4.0, 7.0], [0.0, 7.0]])
    room = PolygonRoom(corners, 3.0)
    planes = room.planes
    rng = np.random.default_rng(12)
    heard = 0
    for _ in range(20):
        source, microphone = np.zeros(3), np.zeros(3)
        while not (room.fits(source[:2], 0.3) and room.fits(microphone[:2], 0.3)):
            source = np.append(rng.uniform(0.0, [8.0, 7.0]), rng.uniform(0.5, 2.5))
            microphone = source + rng.normal(0.0, [0.3, 0.3, 0.2])
        images, orders = _images_heard(corners, 3.0, source, microphone, 1)
        for image in images[orders == 1]:
            wall = int(np.argmin(np.linalg.norm([mirror(source, p) for p in planes] - image, axis=1)))
            others = np.delete(planes, wall, axis=0)
            distinct = [c for order in (2, 3) for c in itertools.permutations(range(len(others)), order)]
            by_distinct = any(np.linalg.norm(_mirrored(source, others[list(c)]) - image) < 0.1 for c in distinct)
            assert bool(explained_as_image(image, source, others, 0.1, max_order=3)) <= by_distinct
            heard += 1
    assert heard >= 60


def _images_heard(corners, height, source, microphone, max_order):
    """pyroomacoustics' image sources (K, 3) up to `max_order` that the microphone hears in the
    floor plan extruded, and their orders (K,)."""
    room = pra.Room.from_corners(corners.T, fs=44100, max_order=max_order, ray_tracing=False)
    room.extrude(height)
    room.add_source(source)
    room.add_microphone(microphone)
    room.image_source_model()
    heard = room.visibility[0][0].astype(bool)
    return room.sources[0].images.T[heard], room.sources[0].orders[heard]


def _mirrored(point, planes):
    """`point` mirrored in each of `planes` in turn."""
    for plane in planes:
        point = mirror(point, plane)
    return point


def test_many_echoes_at_once_answer_as_one_at_a_time():
    rng = np.random.default_rng(2)
    planes = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [-1.0, 0, 0, 6.0], [0, 0, 1.0, 0]])
    sources = rng.uniform(0.5, 4.0, (30, 3))
    # half the echoes are true corner images, half are perturbed by 0.05 to 0.5 m
    virtual = np.array([mirror(mirror(s, planes[k % 4]), planes[(k + 1) % 4]) for k, s in enumerate(sources)])
    virtual[::2] += rng.uniform(0.05, 0.5, (15, 3))
    tolerance = rng.uniform(0.02, 0.3, 30)
    together = explained_as_image(virtual, sources, planes, tolerance)
    alone = [explained_as_image(v, s, planes, t) for v, s, t in zip(virtual, sources, tolerance)]
    assert together.tolist() == alone
    assert 0 < sum(alone) < 30


def test_a_mirror_the_image_lies_on_explains_nothing():
    """Mirrored in a wall, then in a plane passing within 2 cm of that image (a phantom from
    elsewhere, say): the second mirror barely moves it, so the wall's own echo is no
    higher-order image of the two; a corner's echo still is."""
    source = np.array([1.0, 1.0, 1.2])
    wall, floor = np.array([-1.0, 0.0, 0.0, 4.0]), np.array([0.0, 0.0, 1.0, 0.0])
    image = mirror(source, wall)
    normal = np.array([0.6, -0.8, 0.0])
    through = np.append(normal, 0.02 - normal @ image)
    assert not explained_as_image(image, source, [wall, through], 0.1)
    assert explained_as_image(mirror(mirror(source, wall), floor), source, [wall, through, floor], 0.1)


def test_image_search_agrees_with_every_chain_of_planes_enumerated():
    """The depth-first search against brute force: every ordered chain of 2 or 3 planes, none
    twice in a row (itertools.product), mirrored in turn, each mirror reflecting an image that
    lies in front of it (after the first, by more than half the tolerance: a mirror that
    barely moves the image explains nothing); a chain that comes back to a plane explains
    nothing where its image is one of its planes' first-order images, or across a plane
    within 10 degrees of parallel to it."""
    rng = np.random.default_rng(5)
    normals = rng.normal(size=(5, 3))
    planes = np.column_stack([normals / np.linalg.norm(normals, axis=1, keepdims=True), rng.uniform(-3, 3, 5)])
    sources = rng.uniform(-2.0, 2.0, (40, 3))
    chains = [c for order in (2, 3) for c in itertools.product(range(5), repeat=order) if all(a != b for a, b in zip(c, c[1:]))]
    def mirrored(s, chain):
        """The source mirrored along the chain, and whether every mirror had it in front."""
        image, valid = s, True
        for step, j in enumerate(chain):
            valid = valid and planes[j, :3] @ image + planes[j, 3] > (0.0 if step == 0 else 0.025)
            image = mirror(image, planes[j])
        return image, valid

    virtual = []
    for k, s in enumerate(sources):
        # the k-th source's image along a chain (the first valid one from a chain of its own)
        tried = [mirrored(s, chains[(k * 7 + i) % len(chains)]) for i in range(len(chains))]
        image = next((image for image, valid in tried if valid), tried[0][0])
        virtual.append(image + (rng.uniform(0.03, 0.2, 3) if k % 3 == 0 else 0.0))
    virtual = np.array(virtual)

    def brute_force(v, s, order):
        for chain in (c for c in chains if len(c) <= order):
            image, valid = mirrored(s, chain)
            back = len(set(chain)) < len(chain)  # A B A
            if back and abs(planes[chain[0], :3] @ planes[chain[1], :3]) >= np.cos(np.deg2rad(10.0)):
                continue
            once = [mirror(s, planes[j]) for j in chain] if back else []
            if valid and np.linalg.norm(image - v) < 0.05 and all(np.linalg.norm(image - m) >= 0.05 for m in once):
                return True
        return False

    for order in (2, 3):
        expected = [brute_force(v, s, order) for v, s in zip(virtual, sources)]
        assert explained_as_image(virtual, sources, planes, 0.05, max_order=order).tolist() == expected
        assert 0 < sum(expected) < 40


def test_the_maps_explanation_is_the_two_searches_it_stands_for():
    """explained_by_map (one compiled call) against behind_nearer and explained_as_image."""
    from slam.phantoms import behind_nearer, explained_by_map

    rng = np.random.default_rng(9)
    box = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [-1.0, 0, 0, 6.0], [0, -1.0, 0, 5.0], [0, 0, 1.0, 0], [0, 0, -1.0, 3.0]])
    answers = []
    for trial in range(60):
        position = rng.uniform([0.5, 0.5, 0.5], [5.5, 4.5, 2.5])
        confirmed, tentative = box[rng.permutation(6)[:4]], box[rng.permutation(6)[:2]] + [0, 0, 0, rng.uniform(-0.5, 0.5)]
        planes = [confirmed, tentative][trial % 2]
        chain = rng.permutation(len(planes))[: 2 + trial % 2]
        image = position
        for j in chain:
            image = mirror(image, planes[j])
        image = image + rng.normal(0, 0.05, 3)
        own = box[rng.integers(6)]
        every = np.vstack([confirmed, tentative])
        expected = bool(
            explained_as_image(image, position, every[~behind_nearer(every, position, own)], 0.1)
            or explained_as_image(image, position, confirmed[~behind_nearer(confirmed, position, own)], 0.1, max_order=3)
        )
        assert explained_by_map(image, position, 0.1, confirmed, tentative, position, own) == expected
        answers.append(expected)
    assert 0 < sum(answers) < 60


def test_exploration_maps_the_six_planes_and_no_phantom():
    room = ShoeboxRoom([6.0, 5.0, 3.0])
    start = Pose(1.5, 1.5, 1.2, 0.0)
    sequence = mls(15)
    world = SimulatedWorld(room, start, DEFAULT_ARRAY, excitation=sequence, snr_db=None,
                           odometry_noise=OdometryNoise(), rng=np.random.default_rng(0))
    backend = FactorGraphBackend((1.5, 1.5, 1.2, 0.0))
    run_online(world, [backend], 60, array=DEFAULT_ARRAY, excitation=sequence)
    walls = backend.walls()
    assert walls.shape[0] == 6
    for plane in room.planes:
        best = np.max(walls[:, :3] @ plane[:3])
        index = np.argmax(walls[:, :3] @ plane[:3])
        assert best > np.cos(np.deg2rad(0.1))
        assert walls[index, 3] == pytest.approx(plane[3], abs=2e-3)


@pytest.mark.parametrize("seed", range(20))
def test_planner_never_collides_nor_comes_within_half_a_metre(seed):
    """Random shoebox rooms (3 to 15 m sides), random start poses >= 1 m from the walls, 300
    steps of the planner on a map whose walls are 2 cm further than they are, with 5 % / 5
    deg/m odometry errors on every move. Seed 19 used to stall against the wall on its left;
    it also drove to the planner's limit, and before the margin it came 0.479 m from a wall."""
    rng = np.random.default_rng(seed)
    room = ShoeboxRoom(rng.uniform(3.0, 15.0, 3))
    start = Pose(*rng.uniform(1.0, room.dimensions - 1.0), rng.uniform(-np.pi, np.pi))
    world = SimulatedWorld(room, start, DEFAULT_ARRAY, excitation=None, snr_db=None,
                           odometry_noise=OdometryNoise(0.05, 5.0), rng=rng)
    mapped = room.planes + [0.0, 0.0, 0.0, 0.02]
    for _ in range(300):
        pose = world.pose
        world.move(*plan(np.array([pose.x, pose.y, pose.z, pose.heading]), mapped))
        assert min(world.pose.x, world.pose.y, *(room.dimensions[:2] - [world.pose.x, world.pose.y])) >= 0.5
    assert world.collisions == 0
    # and it goes round: never stuck against a wall, never turning on the spot
    assert perimeter_coverage(room, np.array([[p.x, p.y] for p in world.truth])) >= 0.95


@pytest.mark.parametrize("floor_plan, start, heading_deg", [
    # two rooms of benchmarks/bench_hybrid_rooms.py (polygon draws 5 and 0, room 4 of each)
    (((3.594, 6.605), (0.5, 0.605), (3.575, 0.5), (4.949, 2.182), (4.869, 4.55)), (3.654, 3.075, 1.243), -117.66),
    (((0.5, 2.895), (5.176, 0.5), (9.206, 3.722), (7.467, 5.109), (2.085, 4.318)), (6.02, 2.789, 0.829), 62.54),
])
def test_a_short_wall_cutting_off_a_sharp_corner_is_driven_in_front_of(floor_plan, start, heading_deg):
    """The last wall of each room (2.4 m between corners of 59 and 150 degrees; 2.1 m between
    69 and 146) cuts off the sharp corner its neighbours would make. The thesis's planner turns
    1.5 m from both neighbours, where the perpendicular to that wall misses it, so it hears
    no first-order echo of it in 250 steps; going into sharp corners it stands in front of it
    at dozens of poses, and keeps half a metre from every wall."""
    room = PolygonRoom(floor_plan, 3.0)
    pose = Pose(*start, np.deg2rad(heading_deg))
    thesis = drive_with_ideal_ears(room, pose, 250, np.random.default_rng(0),
                                   settings=dataclasses.replace(THESIS_TEXT, start_listens=20))
    assert thesis.sightings[-1] == 0 and np.all(thesis.sightings[:-1] >= 50)
    run = drive_with_ideal_ears(room, pose, 250, np.random.default_rng(0))
    assert np.all(run.sightings >= 20)
    assert run.collisions == 0 and run.clearance_m(room) >= 0.5


@pytest.mark.parametrize("heading_deg", [-158.0, 0.0, 45.0, 100.0])
def test_from_the_middle_of_a_large_room_the_robot_finds_a_wall_and_goes_round(heading_deg):
    """No wall within 3 m on the right: it drives on until a wall ahead turns it, then
    follows the walls round (it used to steer at the far wall and turn on the spot)."""
    room = ShoeboxRoom([10.76, 10.97, 3.04])
    world = SimulatedWorld(room, Pose(5.6, 5.4, 1.1, np.deg2rad(heading_deg)), DEFAULT_ARRAY, excitation=None,
                           snr_db=None, odometry_noise=OdometryNoise(), rng=np.random.default_rng(0))
    for _ in range(300):
        pose = world.pose
        world.move(*plan(np.array([pose.x, pose.y, pose.z, pose.heading]), room.planes))
    truth = np.array([[p.x, p.y] for p in world.truth])
    assert perimeter_coverage(room, truth) >= 0.95
    assert world.collisions == 0


def test_the_walls_heard_at_a_pose_are_the_world_planes_they_came_off():
    rng = np.random.default_rng(4)
    for _ in range(10):
        normal = np.append(rng.normal(size=2), rng.normal(0.0, 0.1))
        plane = np.append(normal / np.linalg.norm(normal), rng.uniform(-3.0, -1.0))  # the robot in front
        pose = Pose(*rng.uniform(-0.5, 0.5, 3), rng.uniform(-np.pi, np.pi))
        if plane[:3] @ pose.position + plane[3] <= 0.2:
            continue
        heard = heard_walls([_observation(plane, pose)], np.array([pose.x, pose.y, pose.z, pose.heading]), 0.5)
        np.testing.assert_allclose(heard, plane[None, :], atol=1e-12)
    assert heard_walls([], np.zeros(4), 0.5).shape == (0, 4)


@pytest.mark.parametrize("seed", range(8))
def test_walls_heard_but_not_yet_mapped_keep_the_robot_off_them(seed):
    """Nothing mapped (echoes too weak for three sightings to confirm a wall before the robot
    reaches it), every wall heard at every pose: 300 steps in a random shoebox touch none and
    keep half a metre from each. Without the walls heard it creeps into them."""
    rng = np.random.default_rng(seed)
    room = ShoeboxRoom(rng.uniform(3.0, 12.0, 3))
    start = Pose(*rng.uniform(1.0, room.dimensions - 1.0), rng.uniform(-np.pi, np.pi))
    for listening in (True, False):
        world = SimulatedWorld(room, start, DEFAULT_ARRAY, excitation=None, snr_db=None,
                               odometry_noise=OdometryNoise(0.02, 2.0), rng=np.random.default_rng(seed))
        nearest = np.inf
        for _ in range(300):
            pose = world.pose
            at = np.array([pose.x, pose.y, pose.z, pose.heading])
            heard = heard_walls([_observation(p, pose) for p in room.planes], at, 0.5) if listening else None
            world.move(*plan(at, np.zeros((0, 4)), heard=heard))
            nearest = min(nearest, world.pose.x, world.pose.y, *(room.dimensions[:2] - [world.pose.x, world.pose.y]))
        if listening:
            assert world.collisions == 0 and nearest >= 0.5
        else:
            assert world.collisions > 0


def _observation(world_plane: np.ndarray, pose: Pose, source: np.ndarray = DEFAULT_ARRAY.source):
    """The exact WallObservation of a world plane (n, d) seen from `pose`."""
    from frontend.observe import WallObservation

    normal = world_plane[:3] @ pose.rotation
    offset = float(world_plane[:3] @ pose.position + world_plane[3])
    virtual = source - 2.0 * (normal @ source + offset) * normal
    return WallObservation(normal, offset, np.eye(3) * 1e-6, virtual, np.zeros(4))


def test_two_equidistant_walls_become_two_landmarks():
    """The robot drives along the diagonal of a corner, so the walls x = 0 and y = 0 stay
    equally far: each sighting must join its own wall, and both must be found exactly."""
    west, south = np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0, 0.0])
    heading = np.pi / 4
    backend = FactorGraphBackend((1.5, 1.5, 5.0, heading))
    step = 0.2
    for k in range(8):
        pose = Pose(1.5 + k * step / np.sqrt(2), 1.5 + k * step / np.sqrt(2), 5.0, heading)
        backend.update(None if k == 0 else PlanarMotion(step, 0.0, 0.0), [_observation(west, pose), _observation(south, pose)])
    walls = backend.walls()
    assert walls.shape[0] == 2
    for truth in (west, south):
        match = walls[np.argmax(walls[:, :3] @ truth[:3])]
        np.testing.assert_allclose(match, truth, atol=1e-6)


def test_a_plane_that_turns_as_the_robot_moves_is_never_confirmed():
    """A second-order echo's bisector plane turns and shifts with the pose: seen from
    positions that it does not fit, it stays tentative, and the real wall is unaffected."""
    south = np.array([0.0, 1.0, 0.0, 0.0])
    backend = FactorGraphBackend((1.5, 1.5, 5.0, 0.0))
    for k in range(8):
        pose = Pose(1.5 + 0.2 * k, 1.5, 5.0, 0.0)
        angle = np.deg2rad(20.0 + 8.0 * k)  # the phantom's normal turns 8 degrees a step
        phantom = np.array([np.cos(angle), np.sin(angle), 0.0, -(np.cos(angle) * pose.x + np.sin(angle) * pose.y) + 3.0 + 0.3 * k])
        backend.update(None if k == 0 else PlanarMotion(0.2, 0.0, 0.0), [_observation(south, pose), _observation(phantom, pose)])
    walls = backend.walls()
    assert walls.shape[0] == 1
    np.testing.assert_allclose(walls[0], south, atol=1e-6)


@pytest.mark.parametrize("backend_name", ["factor_graph", "ekf"])
@pytest.mark.parametrize("offset_m, tilt_deg, landmarks", [(0.04, 1.6, 1), (0.02, 6.0, 1), (0.3, 0.0, 2)])
def test_a_plane_nearly_on_a_confirmed_wall_is_that_wall_not_a_second(backend_name, offset_m, tilt_deg, landmarks):
    """After the wall y = 0 is confirmed, sightings of a plane through points a few cm off it
    and turned 1.6 or 6 degrees (a drifted pose's view of it, or echoes off it fitted with a
    bent direction, outside the gate) never make a second landmark; a step in the wall 30 cm
    deep, facing the same way, does."""
    from slam.ekf import EkfBackend

    south = np.array([0.0, 1.0, 0.0, 0.0])
    tilt = np.deg2rad(tilt_deg)
    normal = np.array([-np.sin(tilt), np.cos(tilt), 0.0])
    shifted = np.append(normal, -normal @ [2.5, offset_m, 0.0])  # through (2.5, offset_m), where it is heard
    start = (1.5, 1.5, 1.2, 0.0)
    backend = FactorGraphBackend(start) if backend_name == "factor_graph" else EkfBackend(start)
    for k in range(10):
        pose = Pose(1.5 + 0.2 * k, 1.5, 1.2, 0.0)
        backend.update(None if k == 0 else PlanarMotion(0.2, 0.0, 0.0), [_observation(south if k < 4 else shifted, pose)])
    walls = backend.walls()
    assert walls.shape[0] == landmarks
    np.testing.assert_allclose(walls[np.argmin(np.abs(walls[:, 3]))], south, atol=1e-5)


def test_a_wall_first_mapped_bent_is_brought_back_by_the_sightings_along_it():
    """The start listens and the first two moves hear the wall y = 0 turned 3 degrees about
    the point they face (an echo bent by a neighbour at every one of them), so it is mapped so.
    Heard true from 32 poses to and fro along it, those sightings miss its gate and gather as
    a tentative plane through its points: they are that wall, and join it. It comes back
    within 0.5 degrees (it stayed at 3 while such sightings were dropped: a bench room's wall
    was mapped 54 mm off that way)."""
    south, east = np.array([0.0, 1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0, 8.0])
    north, floor = np.array([0.0, -1.0, 0.0, 6.0]), np.array([0.0, 0.0, 1.0, 0.0])
    tilt = np.deg2rad(3.0)
    normal = np.array([-np.sin(tilt), np.cos(tilt), 0.0])
    bent = np.append(normal, -normal @ [1.5, 0.0, 0.0])

    def heard(plane, pose):  # a direction known to some 0.5 degrees, an offset to 0.3 mm
        return dataclasses.replace(_observation(plane, pose), covariance=np.diag([0.013, 0.0003, 0.013]) ** 2)

    backend = FactorGraphBackend((1.5, 1.5, 1.2, 0.0))
    x, start_listens, bent_moves = 1.5, 20, 2
    for k in range(start_listens + bent_moves + 32):
        forward = 0.0 if k < start_listens else (0.2 if (k - start_listens) % 16 < 8 else -0.2)
        x += forward
        pose = Pose(x, 1.5, 1.2, 0.0)
        wall = bent if k < start_listens + bent_moves else south
        backend.update(None if k == 0 else PlanarMotion(forward, 0.0, 0.0), [heard(p, pose) for p in (wall, east, north, floor)])
    walls = backend.walls()
    facing = walls[walls[:, :3] @ south[:3] > np.cos(np.deg2rad(10.0))]
    assert facing.shape[0] == 1  # not a second landmark
    assert np.degrees(np.arccos(facing[0, :3] @ south[:3])) < 0.5
    assert abs(facing[0, :3] @ [1.5, 0.0, 0.0] + facing[0, 3]) < 0.01


def test_the_ekf_measurement_jacobian_against_central_differences():
    from slam.ekf import measurement

    floor = np.array([1e-3, 2e-3])

    rng = np.random.default_rng(6)
    for point in ([2.0, -1.0, 0.5], [-0.3, 4.0, 0.0], [-3.0, -0.2, -1.0]):
        point = np.array(point)
        a = rng.normal(size=(3, 3)) * 1e-2
        covariance = a @ a.T
        z, carried = measurement(point, covariance, floor)

        def z_of(p):
            return np.array([np.arctan2(-p[1], -p[0]), np.hypot(p[0], p[1])])

        jacobian = np.column_stack([(z_of(point + e * 1e-6) - z_of(point - e * 1e-6)) / 2e-6 for e in np.eye(3)])
        np.testing.assert_allclose(z, z_of(point))
        np.testing.assert_allclose(carried, jacobian @ covariance @ jacobian.T + np.diag(floor**2), rtol=1e-6)


def test_the_ekf_confirms_a_wall_behind_an_unconfirmed_one():
    """A wall seen three times from only two places stays tentative, ahead of one seen from
    three places, which is confirmed: dropping that one from the tentative list once compared
    the two lists' arrays (a crash)."""
    from slam.ekf import EkfBackend

    west, south = np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0, 0.0])
    backend = EkfBackend((1.5, 1.5, 5.0, 0.0))
    seen = {0: [west, west, south], 1: [west, south], 2: [south]}
    for k in range(3):
        pose = Pose(1.5 + 0.2 * k, 1.5, 5.0, 0.0)
        backend.update(None if k == 0 else PlanarMotion(0.2, 0.0, 0.0), [_observation(plane, pose) for plane in seen[k]])
    walls = backend.walls()
    assert walls.shape[0] == 1
    np.testing.assert_allclose(walls[0], south, atol=1e-6)


WEST, EAST = np.array([1.0, 0.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0, 6.0])


def _parallel_phantom(pose: Pose):
    """The echo off both side walls: an image 2 L away, whose bisector plane (x = 7.5 here)
    is parallel to them and stays put while the robot drives along them."""
    from frontend.observe import WallObservation

    source = DEFAULT_ARRAY.source
    speaker = pose.position + pose.rotation @ source
    image = pose.rotation.T @ (mirror(mirror(speaker, WEST), EAST) - pose.position)
    normal = (source - image) / np.linalg.norm(source - image)
    return WallObservation(normal, float(-normal @ (source + image) / 2), np.eye(3) * 1e-6, image, np.zeros(4))


@pytest.mark.parametrize("backend_name", ["factor_graph", "ekf"])
def test_a_phantom_confirmed_before_its_walls_is_taken_out(backend_name):
    """Confirmed before the side walls are known, the phantom must go once they explain its
    echoes, and the wall its echo came from must stay (it is explained by the phantom and the
    other wall too, but the phantom lies behind that wall)."""
    from slam.ekf import EkfBackend

    start = (1.5, 1.0, 1.2, np.pi / 2)
    backend = FactorGraphBackend(start) if backend_name == "factor_graph" else EkfBackend(start)
    for k in range(31):
        pose = Pose(1.5, 1.0 + 0.2 * k, 1.2, np.pi / 2)
        seen = [_parallel_phantom(pose)] + ([_observation(WEST, pose), _observation(EAST, pose)] if k >= 4 else [])
        backend.update(None if k == 0 else PlanarMotion(0.2, 0.0, 0.0), seen)
    walls = backend.walls()
    assert walls.shape[0] == 2
    for truth in (WEST, EAST):
        np.testing.assert_allclose(walls[np.argmax(walls[:, :3] @ truth[:3])], truth, atol=1e-5)
    assert np.all(np.abs(backend.accepted[1][:, 0]) < 2.0)  # no map point 6 m away


def test_both_backends_file_the_same_observations_the_same_way():
    """One association policy: fed the same exact sightings of four walls with perfect
    odometry, the factor graph and the EKF confirm the same walls at the same step and take
    the same observations as map points; only their estimators differ."""
    from slam.ekf import EkfBackend

    walls = [np.array([1.0, 0, 0, 0]), np.array([0, 1.0, 0, 0]), np.array([-1.0, 0, 0, 6.0]), np.array([0, -1.0, 0, 5.0])]
    start = (1.5, 1.5, 1.2, 0.3)
    graph, ekf = FactorGraphBackend(start), EkfBackend(start)
    confirmed = {"graph": [], "ekf": []}
    for k in range(12):
        pose = Pose(1.5 + 0.2 * k * np.cos(0.3), 1.5 + 0.2 * k * np.sin(0.3), 1.2, 0.3)
        seen = [_observation(w, pose) for w in walls[: 2 + k % 3]]
        for backend, name in ((graph, "graph"), (ekf, "ekf")):
            backend.update(None if k == 0 else PlanarMotion(0.2, 0.0, 0.0), seen)
            confirmed[name].append(backend.walls().shape[0])
    assert confirmed["graph"] == confirmed["ekf"] and confirmed["graph"][-1] == 4
    for a, b in zip(graph.accepted, ekf.accepted):
        np.testing.assert_array_equal(a, b)
    for plane in walls:
        for estimated in (graph.walls(), ekf.walls()):
            np.testing.assert_allclose(estimated[np.argmax(estimated[:, :3] @ plane[:3])], plane, atol=1e-5)


def test_world_planes_agree_with_gtsams_plane_transform():
    from slam.association import world_planes

    rng = np.random.default_rng(4)
    for _ in range(10):
        pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.uniform(-1, 1, 3)), rng.uniform(-3, 3, 3))
        wall_point = rng.normal(size=3) * 3
        expected = plane_from_wall_point(wall_point).transform(pose.inverse()).planeCoefficients()
        np.testing.assert_allclose(world_planes(wall_point, pose.rotation().matrix(), pose.translation())[0], expected, atol=1e-12)


def test_the_robot_listens_at_its_start_pose_before_it_moves():
    """`start_listens` measurements at the known start pose, then the planner drives."""
    from slam.planner import PlannerSettings

    room = ShoeboxRoom([6.0, 5.0, 3.0])
    world = SimulatedWorld(room, Pose(1.5, 1.5, 1.2, 0.0), DEFAULT_ARRAY, excitation=None, snr_db=None,
                           odometry_noise=OdometryNoise(0.02, 2.0), rng=np.random.default_rng(0))
    backend = FactorGraphBackend((1.5, 1.5, 1.2, 0.0), (0.02, 2.0))
    timings = run_online(world, [backend], 8, array=DEFAULT_ARRAY, excitation=None, planner=PlannerSettings(start_listens=5))
    truth = world.truth_array()
    assert truth.shape == (9, 4) and timings.frontend.shape == (9,)  # 8 moves, 9 measurements
    np.testing.assert_array_equal(truth[:6], np.repeat(truth[:1], 6, axis=0))  # 5 moves that stand still
    assert np.linalg.norm(truth[8, :2] - truth[5, :2]) > 0.05
    np.testing.assert_allclose(backend.poses()[:6, :3], truth[:6, :3], atol=1e-4)  # the odometry floor
