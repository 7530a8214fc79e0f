"""One data-association policy for every backend: gating, tentative planes, confirmation,
phantom tests and retirement. The backends differ only in their estimator.

Each step, a backend hands the policy its pose estimate (with covariance), the frontend's
observations and its current estimates of the confirmed planes. An observation joins the
confirmed plane nearest in Mahalanobis distance inside the gate (on the wall point, where the
frontend's covariance lives); otherwise, unless known planes explain its echo as a
higher-order image, it joins the nearest tentative plane inside the gate or starts one. A
tentative plane is confirmed once sightings from `confirmations` distinct poses agree on it
and most of them are not images of planes known since, unless it nearly coincides with a
confirmed plane: a wall seen from a drifted pose, or heard truer than it was first mapped, is
that wall, not a second landmark, and its sightings join it. One not seen for
`tentative_steps` steps is dropped. A second-order image's plane turns and
shifts as the robot moves, so it never collects consistent sightings. A confirmed plane most
of whose latest echoes turn out to be images of the other confirmed planes is retired
(`retire`).

The policy also keeps the map points: every sighting that joined a plane still confirmed.
"""

from __future__ import annotations

from array import array
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from frontend.observe import WallObservation
from frontend.settings import check_bounds, setting
from slam.gating import LANDMARK_SIGMAS, gate_distances
from slam.phantoms import EXPLAINED_M, behind_nearer, explained_as_image, explained_by_map


@dataclass(frozen=True)
class AssociationSettings:
    """Which observations join which plane, and when a plane is believed (every backend)."""

    SECTION: ClassVar[str] = "association"

    min_confidence: float = setting(
        0.5, "observations the frontend gives a lower first-order confidence are not used", low=0.0, high=1.0
    )
    gate_chi2: float = setting(16.3, "gate on an observation's squared Mahalanobis distance (chi-square(3) at 99.9 %)",
                               above=0.0)
    landmark_normal_sigma_rad: float = setting(
        LANDMARK_SIGMAS[0], "uncertainty allowed for a plane's own normal estimate in the gate (rad)", low=0.0
    )
    landmark_offset_sigma_m: float = setting(
        LANDMARK_SIGMAS[1], "uncertainty allowed for a plane's own offset estimate in the gate (m)", low=0.0
    )
    floor_normal_sigma_rad: float = setting(
        2e-4, "least uncertainty of one observation's normal (rad), in the gate and the factor graph's factors", above=0.0
    )
    floor_offset_sigma_m: float = setting(
        2e-4, "least uncertainty of one observation's offset (m), in the gate and the factor graph's factors", above=0.0
    )
    confirmations: int = setting(3, "sightings from distinct poses that confirm a tentative plane", low=1)
    min_baseline_m: float = setting(0.1, "poses this far apart (m) count as distinct", low=0.0)
    min_baseline_deg: float = setting(float(np.rad2deg(0.05)), "poses turned this far apart (degrees) count as distinct",
                                      low=0.0)
    tentative_steps: int = setting(40, "a tentative plane not seen for this many steps is dropped", low=1)
    duplicate_deg: float = setting(
        10.0, "a tentative plane facing within this angle (degrees) of a confirmed plane near it is that plane, never a second",
        low=0.0, high=90.0,
    )
    duplicate_m: float = setting(
        0.1, "how near (m, median over its wall points) a confirmed plane passes for a tentative plane to be that plane",
        low=0.0,
    )
    explained_m: float = setting(
        EXPLAINED_M, "an echo this near (m) a known higher-order image is that image (more where it is less certain)",
        low=0.0,
    )
    retire_fraction: float = setting(
        0.5, "a plane with at least this fraction of its latest echoes explained as images is a phantom", above=0.0,
        high=1.0,
    )
    retire_sample: int = setting(20, "how many of a plane's latest echoes the phantom test looks at", low=1)
    retire_every_steps: int = setting(10, "how often (steps) confirmed planes are tested for phantoms", low=1)

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class PoseEstimate:
    """A backend's estimate of the robot's pose at a step (world frame)."""

    index: int
    rotation: NDArray[np.float64]  # (3, 3), robot to world
    translation: NDArray[np.float64]  # (3,), m
    covariance: NDArray[np.float64]  # (6, 6), GTSAM's tangent order: body rotation, body translation


@dataclass(frozen=True, eq=False)  # compared by identity: its fields hold arrays
class Sighting:
    """One observation filed by the policy: which pose, what was measured (robot frame), the
    plane it shows in the world (from the pose estimate at the time), and where its echo's
    image source and the loudspeaker were."""

    pose_index: int
    wall_point: NDArray[np.float64]  # robot frame, m
    covariance: NDArray[np.float64]  # the wall point's, m^2
    world_plane: NDArray[np.float64]  # (nx, ny, nz, d)
    virtual_source: NDArray[np.float64]  # world frame
    source: NDArray[np.float64]  # world frame
    tolerance_m: float  # how near a known higher-order image explains it
    world_point: NDArray[np.float64]  # the wall point in the world, from the pose estimate at the time


@dataclass(eq=False)
class _Tentative:
    plane: NDArray[np.float64]  # the first sighting's world plane: tentative planes keep it
    sightings: list[Sighting]
    last_step: int


@dataclass(frozen=True)
class Promotion:
    """A tentative plane confirmed this step: its landmark number, its world plane (the first
    sighting's) and the sightings that confirmed it."""

    landmark: int
    plane: NDArray[np.float64]
    sightings: tuple[Sighting, ...]


@dataclass(frozen=True)
class StepAssociation:
    """What a step's observations did: planes confirmed, then sightings that joined confirmed
    planes (those just confirmed included), in the order of the observations; then the
    sightings of tentative planes found to be confirmed ones, which join them (a wall seen
    from a drifted pose, or heard truer than it was first mapped), those of earlier poses
    included: they missed the plane's gate, and only an estimator that weighs them robustly
    should take them."""

    promoted: tuple[Promotion, ...]
    joined: tuple[tuple[int, Sighting], ...]
    merged: tuple[tuple[int, Sighting], ...] = ()


@dataclass
class _Landmark:
    """A confirmed plane's record: its map points, its latest echoes, and the two wall points
    furthest apart along it (where it was heard from end to end)."""

    pose_index: array = field(default_factory=lambda: array("q"))
    wall_points: array = field(default_factory=lambda: array("d"))
    echoes: deque = field(default_factory=deque)  # (virtual_source, source, tolerance_m)
    along: NDArray[np.float64] | None = None  # a fixed direction along the plane (world frame)
    ends: list = field(default_factory=list)  # [(position along, world point)] x 2: the extremes

    def add(self, sighting: Sighting, sample: int) -> None:
        self.pose_index.append(sighting.pose_index)
        self.wall_points.extend(sighting.wall_point)
        self.echoes.append((sighting.virtual_source, sighting.source, sighting.tolerance_m))
        while len(self.echoes) > sample:
            self.echoes.popleft()
        if self.along is None:
            n = sighting.world_plane[:3]
            horizontal = np.array([-n[1], n[0], 0.0])
            # a floor or ceiling has no "along": any horizontal direction will do
            self.along = horizontal / np.linalg.norm(horizontal) if np.linalg.norm(horizontal) > 1e-6 else np.array([1.0, 0.0, 0.0])
        position = float(self.along @ sighting.world_point)
        if not self.ends:
            self.ends = [(position, sighting.world_point), (position, sighting.world_point)]
        elif position < self.ends[0][0]:
            self.ends[0] = (position, sighting.world_point)
        elif position > self.ends[1][0]:
            self.ends[1] = (position, sighting.world_point)


def world_planes(wall_points: NDArray[np.float64], rotation: NDArray[np.float64], translation: NDArray[np.float64]) -> NDArray[np.float64]:
    """The planes (rows nx, ny, nz, d, world frame) whose nearest points to the robot are the
    wall points (robot frame, rows): n = R (-w / |w|), d = |w| - n . t."""
    w = np.asarray(wall_points, dtype=np.float64).reshape(-1, 3)
    distance = np.sqrt(np.sum(w * w, axis=1))
    normals = (-w / distance[:, None]) @ rotation.T
    return np.column_stack([normals, distance - normals @ translation])


#: A backend's current estimate of an earlier pose: its position (world frame, m) and yaw (rad).
PoseLookup = Callable[[int], tuple[NDArray[np.float64], float]]


class AssociationPolicy:
    """The tentative -> confirmed -> retired lifecycle of wall planes, for any backend.

    Parameters
    ----------
    settings : AssociationSettings
    source : (3,) array
        The loudspeaker in the robot frame (m).
    pose_of : callable
        The backend's current estimate of the pose of a step (this step's included): whether
        sightings came from distinct poses is judged on the latest estimates.
    """

    def __init__(self, settings: AssociationSettings, source: NDArray[np.float64], pose_of: PoseLookup):
        self.settings = settings
        self._source = np.asarray(source, dtype=np.float64)
        self._pose_of = pose_of
        self._tentative: list[_Tentative] = []
        self._landmarks: dict[int, _Landmark] = {}
        self._next = 0

    @property
    def landmarks(self) -> list[int]:
        """The confirmed planes' numbers."""
        return list(self._landmarks)

    def associate(
        self, pose: PoseEstimate, observations: Sequence[WallObservation], planes: Mapping[int, NDArray[np.float64]]
    ) -> StepAssociation:
        """File one step's observations.

        Parameters
        ----------
        pose : PoseEstimate
            The backend's current pose estimate and its covariance.
        observations : sequence of WallObservation
            The step's observations (robot frame); those below `min_confidence` are ignored.
        planes : mapping
            The backend's current estimate of every confirmed plane, landmark -> (nx, ny, nz, d).

        Returns
        -------
        StepAssociation
        """
        s = self.settings
        used = [o for o in observations if o.first_order_confidence >= s.min_confidence]
        promoted: list[Promotion] = []
        joined: list[tuple[int, Sighting]] = []
        merged: list[tuple[int, Sighting]] = []
        known = {key: np.asarray(planes[key], dtype=np.float64) for key in self._landmarks}
        sightings = self._sightings(pose, used)
        nearest: list[int | None] = []  # the confirmed plane each sighting joins, from `first` on
        first = 0
        for i, sighting in enumerate(sightings):
            if i - first == len(nearest):  # at the start, and after a plane joined the map
                keys, first = list(known), i
                rows = np.array([known[k] for k in keys]).reshape(-1, 4)
                gate = self._gate(rows, pose, sightings[i:])
                best = np.argmin(gate, axis=1) if gate.shape[1] else np.zeros(gate.shape[0], dtype=np.int64)
                inside = gate[np.arange(gate.shape[0]), best] < s.gate_chi2 if gate.shape[1] else np.zeros(gate.shape[0], bool)
                nearest = [keys[b] if ok else None for b, ok in zip(best.tolist(), inside.tolist())]
            key = nearest[i - first]
            if key is not None:
                self._landmarks[key].add(sighting, s.retire_sample)
                joined.append((key, sighting))
                continue
            promotion = self._join_tentative(sighting, pose, known)
            if isinstance(promotion, Promotion):
                promoted.append(promotion)
                known[promotion.landmark] = promotion.plane
                nearest = nearest[: i - first + 1]  # the rest again, against the new map
            elif promotion is not None:  # a confirmed plane after all
                key, gathered = promotion
                for x in gathered:
                    self._landmarks[key].add(x, s.retire_sample)
                merged.extend((key, x) for x in gathered)
        self._tentative = [t for t in self._tentative if pose.index - t.last_step <= s.tentative_steps]
        return StepAssociation(tuple(promoted), tuple(joined), tuple(merged))

    def _sightings(self, pose: PoseEstimate, observations: Sequence[WallObservation]) -> list[Sighting]:
        """The observations as sightings: the plane each shows in the world, its image source
        and the loudspeaker in the world, and how near a known higher-order image must come to
        explain the echo."""
        if not observations:
            return []
        wall_points = np.array([o.wall_point for o in observations])
        covariances = np.array([o.covariance for o in observations])
        virtual = np.array([o.virtual_source for o in observations])
        spread = np.sqrt(np.diag(pose.covariance))  # GTSAM's tangent order
        # the image source is twice as far out as the wall point, and as uncertain twice over;
        # in the world it also moves with the pose's uncertainty, the heading's times its range
        pose_spread = np.sqrt(np.sum(virtual * virtual, axis=1)) * spread[2] + np.hypot(spread[3], spread[4])
        tolerance = np.maximum(
            self.settings.explained_m, 6.0 * np.sqrt(np.trace(covariances, axis1=1, axis2=2)) + 3.0 * pose_spread
        )
        planes = world_planes(wall_points, pose.rotation, pose.translation)
        world_virtual = virtual @ pose.rotation.T + pose.translation
        world_points = wall_points @ pose.rotation.T + pose.translation
        source = pose.rotation @ self._source + pose.translation
        return [
            Sighting(pose.index, w, c, p, v, source, float(t), q)
            for w, c, p, v, t, q in zip(wall_points, covariances, planes, world_virtual, tolerance, world_points)
        ]

    def _gate(self, rows: NDArray[np.float64], pose: PoseEstimate, sightings: Sequence[Sighting]) -> NDArray[np.float64]:
        s = self.settings
        return gate_distances(
            rows, pose.rotation, pose.translation, pose.covariance,
            np.array([x.wall_point for x in sightings]).reshape(-1, 3), np.array([x.covariance for x in sightings]).reshape(-1, 3, 3),
            (s.floor_normal_sigma_rad, s.floor_offset_sigma_m), (s.landmark_normal_sigma_rad, s.landmark_offset_sigma_m),
        )

    def _join_tentative(
        self, sighting: Sighting, pose: PoseEstimate, known: Mapping[int, NDArray[np.float64]]
    ) -> Promotion | tuple[int, list[Sighting]] | None:
        """File an echo no confirmed plane takes: nothing if known planes explain it, else with
        the nearest tentative plane inside the gate, or as a new one. A Promotion if that
        confirmed a plane; the confirmed plane and the tentative's sightings if that showed
        the tentative to be a confirmed plane."""
        s = self.settings
        confirmed = np.array(list(known.values())).reshape(-1, 4)
        if self._explained(sighting, sighting.world_plane, confirmed, pose.translation):
            return None
        tentative_planes = np.array([t.plane for t in self._tentative]).reshape(-1, 4)
        distances = self._gate(tentative_planes, pose, [sighting])[0]
        if not (distances.size and distances.min() < s.gate_chi2):
            self._tentative.append(_Tentative(sighting.world_plane, [sighting], pose.index))
            return None
        tentative = self._tentative[int(np.argmin(distances))]
        tentative.sightings.append(sighting)
        tentative.last_step = pose.index
        if self._distinct_poses(tentative.sightings) < s.confirmations:
            return None
        # a phantom after all if most of its echoes are images of planes known since
        explained = sum(self._explained(x, tentative.plane, confirmed, pose.translation, tentative) for x in tentative.sightings)
        self._tentative.remove(tentative)
        if explained >= s.retire_fraction * len(tentative.sightings):
            return None
        same = self._duplicate(tentative, confirmed)
        if same is not None:
            return list(known)[same], tentative.sightings
        key = self._next
        self._next += 1
        landmark = self._landmarks[key] = _Landmark()
        for x in tentative.sightings:
            landmark.add(x, s.retire_sample)
        return Promotion(key, tentative.plane, tuple(tentative.sightings))

    def _explained(self, sighting: Sighting, plane, confirmed, position, exclude: _Tentative | None = None) -> bool:
        """Whether known planes explain the echo, seen as `plane`, as a higher-order image:
        second order with the tentative planes seen more than once too, third order with the
        confirmed ones. (A plane seen once is as often a phantom as a wall, and with the
        tolerance a long drive leaves, pairs of such chance planes explain true walls' echoes.)"""
        tentative = np.array([t.plane for t in self._tentative if t is not exclude and len(t.sightings) > 1]).reshape(-1, 4)
        return explained_by_map(sighting.virtual_source, sighting.source, sighting.tolerance_m, confirmed, tentative, position, plane)

    def _duplicate(self, tentative: _Tentative, confirmed: NDArray[np.float64]) -> int | None:
        """The row of the confirmed plane nearest the tentative one's sightings' wall points of
        those facing its way and passing through them (within `duplicate_deg` and
        `duplicate_m`), or None."""
        s = self.settings
        same_facing = confirmed[:, :3] @ tentative.plane[:3] >= np.cos(np.deg2rad(s.duplicate_deg))
        points = np.array([x.world_point for x in tentative.sightings])
        distance = np.median(np.abs(points @ confirmed[:, :3].T + confirmed[:, 3]), axis=0)
        distance[~same_facing] = np.inf
        return int(np.argmin(distance)) if distance.size and distance.min() <= s.duplicate_m else None

    def _distinct_poses(self, sightings: Sequence[Sighting]) -> int:
        """How many sightings come from poses that differ from each other by the baseline (on
        the backend's latest estimates of those poses)."""
        s = self.settings
        turn = np.deg2rad(s.min_baseline_deg)
        kept: list[tuple[NDArray[np.float64], float]] = []
        for x in sightings:
            position, yaw = self._pose_of(x.pose_index)
            if all(
                np.linalg.norm(position - other) >= s.min_baseline_m
                or abs((yaw - other_yaw + np.pi) % (2 * np.pi) - np.pi) >= turn
                for other, other_yaw in kept
            ):
                kept.append((position, yaw))
        return len(kept)

    def retire(self, planes: Mapping[int, NDArray[np.float64]], position: NDArray[np.float64]) -> list[int]:
        """The confirmed planes to drop now: those most of whose latest echoes are higher-order
        images of the other confirmed planes (seen before those planes were known). Planes
        behind a nearer one are looked at first and explain nothing. Their records go.

        Parameters
        ----------
        planes : mapping
            The backend's current estimate of every confirmed plane.
        position : (3,) array
            The robot's estimated position (world frame, m).

        Returns
        -------
        list of int
            The landmarks retired, for the backend to remove from its estimator.
        """
        s = self.settings
        current = {key: np.asarray(planes[key], dtype=np.float64) for key in self._landmarks}
        rows = np.array(list(current.values())).reshape(-1, 4)
        behind = dict(zip(current, behind_nearer(rows, position)))
        retired = []
        for key in sorted(current, key=lambda k: not behind[k]):  # stable: behind ones first
            others = np.array([p for k, p in current.items() if k != key]).reshape(-1, 4)
            others = others[~behind_nearer(others, position, current[key])]
            echoes = self._landmarks[key].echoes
            if not echoes:
                continue
            virtual, source, tolerance = (np.array(column) for column in zip(*echoes))
            explained = explained_as_image(virtual, source, others, tolerance, max_order=3)
            if np.count_nonzero(explained) >= s.retire_fraction * len(echoes):
                del self._landmarks[key], current[key]
                retired.append(key)
        return retired

    def extents(self, planes: Mapping[int, NDArray[np.float64]]) -> dict[int, NDArray[np.float64]]:
        """Where each confirmed plane was heard from end to end: its two furthest-apart wall
        points (world frame, placed with the pose estimates of when they were heard) moved
        onto the plane's current estimate, landmark -> (2, 3)."""
        out = {}
        for key, landmark in self._landmarks.items():
            plane = np.asarray(planes[key], dtype=np.float64)
            ends = np.array([point for _, point in landmark.ends])
            out[key] = ends - (ends @ plane[:3] + plane[3])[:, None] * plane[:3]
        return out

    def accepted(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The map points: every sighting that joined a plane still confirmed, as (pose index
        (P,), wall point in the robot frame (P, 3)), in order of the poses."""
        if not self._landmarks:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        index = np.concatenate([np.frombuffer(m.pose_index, dtype=np.int64) for m in self._landmarks.values()])
        points = np.concatenate([np.frombuffer(m.wall_points, dtype=np.float64) for m in self._landmarks.values()]).reshape(-1, 3)
        order = np.argsort(index, kind="stable")
        return index[order], points[order]
