"""Higher-order images: the loudspeaker mirrored in two or three planes in turn. The echo of
such an image is real, but the bisector plane of the loudspeaker and that image is a phantom
wall; the ears test it against the walls of their own scan, the association against the map."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

#: An echo whose image source lies this near (m) the second-order image of two known planes
#: is that image, not a wall (more where the image source itself is less certain); the least
#: tolerance, `AssociationSettings.explained_m`, is the user's.
EXPLAINED_M = 0.1


def mirror(point: NDArray[np.float64], plane: NDArray[np.float64]) -> NDArray[np.float64]:
    """`point` mirrored in the plane (nx, ny, nz, d), n unit."""
    return point - 2.0 * (plane[:3] @ point + plane[3]) * plane[:3]


def explained_as_image(
    virtual_source: NDArray[np.float64],
    source: NDArray[np.float64],
    planes: list[NDArray[np.float64]] | NDArray[np.float64],
    tolerance_m: float | NDArray[np.float64] = EXPLAINED_M,
    max_order: int = 2,
) -> NDArray[np.bool_]:
    """Whether the image source is the loudspeaker mirrored in two to `max_order` known
    planes in turn, never the same one twice in a row (all in one frame: the world's for the
    map, the robot's for one scan): a higher-order echo, whose bisector plane is a phantom. In
    a small room third-order echoes are strong enough to be heard; a robot driving along a wall
    sees their phantom planes stay put. A chain that comes back to a plane, A B A, is one
    mirror, B mirrored in A: in a corner sharper than a right angle a phantom of its own, but
    between perpendicular planes B itself (floor, wall, floor is the wall's own image), so a
    chain whose image is one of its planes' first-order images explains nothing; and B
    mirrored in a parallel A may be another wall, so A and B must be at least 10 degrees from
    parallel (`PARALLEL_COSINE`).

    Several echoes at once: `virtual_source` and `source` (S, 3), `tolerance_m` (S,) or one
    value; the answer is then (S,), else a 0-d array."""
    p = np.asarray(planes, dtype=np.float64).reshape(-1, 4)
    virtual = np.asarray(virtual_source, dtype=np.float64)
    echoes = virtual.reshape(-1, 3)
    sources = np.broadcast_to(np.asarray(source, dtype=np.float64), virtual.shape).reshape(-1, 3)
    tolerance = np.broadcast_to(np.asarray(tolerance_m, dtype=np.float64), virtual.shape[:-1]).reshape(-1)
    explained = explained_kernel(
        np.ascontiguousarray(echoes), np.ascontiguousarray(sources), np.ascontiguousarray(p[:, :3]),
        np.ascontiguousarray(p[:, 3]), np.ascontiguousarray(tolerance), int(max_order),
    )
    return explained.reshape(virtual.shape[:-1])


#: A chain comes back to a plane (A B A) only across one at least 10 degrees from parallel to
#: it: B mirrored in a parallel A is a plane parallel to both, and where a room has three such
#: walls equally spaced (an L-shaped room's x = 0, 4 and 8 m) it is the third wall itself,
#: whose echo would be explained away.
PARALLEL_COSINE = np.cos(np.deg2rad(10.0))


@njit(cache=True)
def _cosine(normals, i, j):
    """The cosine between the unit normals of planes i and j."""
    return normals[i, 0] * normals[j, 0] + normals[i, 1] * normals[j, 1] + normals[i, 2] * normals[j, 2]


@njit(cache=True)
def explained_kernel(virtual, source, normals, offsets, tolerance, max_order):
    """Depth-first over the chains of planes, up to max_order mirrors, per echo."""
    n_planes = normals.shape[0]
    explained = np.zeros(virtual.shape[0], dtype=np.bool_)
    images = np.empty((max_order + 1, 3))  # images[k]: the source after k mirrors
    chain = np.empty(max_order, dtype=np.int64)  # the plane of each mirror
    next_plane = np.empty(max_order, dtype=np.int64)
    for e in range(virtual.shape[0]):
        for axis in range(3):
            images[0, axis] = source[e, axis]
        depth, next_plane[0] = 0, 0
        while depth >= 0 and not explained[e]:
            j = next_plane[depth]
            if j == n_planes:
                depth -= 1
                continue
            next_plane[depth] = j + 1
            if depth >= 1 and chain[depth - 1] == j:
                continue  # the same mirror twice in a row undoes itself
            repeated = False
            for level in range(depth - 1):
                repeated = repeated or chain[level] == j
            if repeated and abs(_cosine(normals, j, chain[depth - 1])) >= PARALLEL_COSINE:
                continue  # B mirrored in a parallel A may be a wall (PARALLEL_COSINE)
            chain[depth] = j
            side = offsets[j]
            for axis in range(3):
                side += images[depth, axis] * normals[j, axis]
            # a mirror reflects what lies in front of it, and one that barely moves the image
            # (an image on its plane) explains nothing the shorter chain does not
            if side <= (0.0 if depth == 0 else 0.5 * tolerance[e]):
                continue
            distance2 = 0.0
            for axis in range(3):
                images[depth + 1, axis] = images[depth, axis] - 2.0 * side * normals[j, axis]
                distance2 += (images[depth + 1, axis] - virtual[e, axis]) ** 2
            if depth >= 1 and distance2 < tolerance[e] ** 2 and not (repeated and _on_a_first_order_image(
                    images[depth + 1], source[e], normals, offsets, chain[: depth + 1], tolerance[e])):
                explained[e] = True
            elif depth + 1 < max_order:
                depth += 1
                next_plane[depth] = 0
    return explained


@njit(cache=True)
def _on_a_first_order_image(image, source, normals, offsets, chain, tolerance):
    """Whether `image` lies within `tolerance` of the loudspeaker mirrored once in a plane of
    `chain`: a chain that uses a plane twice, A B A, is one mirror, in B mirrored in A, and
    where A and B are perpendicular that is B itself, whose echo is a wall's."""
    for j in chain:
        side = offsets[j]
        for axis in range(3):
            side += source[axis] * normals[j, axis]
        distance2 = 0.0
        for axis in range(3):
            distance2 += (source[axis] - 2.0 * side * normals[j, axis] - image[axis]) ** 2
        if distance2 < tolerance**2:
            return True
    return False


def partner_images(virtual_source: NDArray[np.float64], source: NDArray[np.float64], planes: NDArray[np.float64]) -> NDArray[np.float64]:
    """(2, 3) for one plane A (nx, ny, nz, d), (K, 2, 3) for K planes: the first-order image
    source of each wall B that would make `virtual_source` the second-order image of A and B:
    mirrored in A then B (B bisects the loudspeaker's image in A and the echo's), or in B then
    A (B's image is the echo's mirrored in A)."""
    p = np.asarray(planes, dtype=np.float64)
    a = np.ascontiguousarray(p.reshape(-1, 4))
    pairs = partner_kernel(np.ascontiguousarray(virtual_source, dtype=np.float64), np.ascontiguousarray(source, dtype=np.float64), a)
    return pairs.reshape(p.shape[:-1] + (2, 3))


@njit(cache=True)
def partner_kernel(virtual, source, planes):
    """`partner_images` of K planes (K, 4): (K, 2, 3)."""
    pairs = np.empty((planes.shape[0], 2, 3))
    in_a, normal = np.empty(3), np.empty(3)
    for k in range(planes.shape[0]):
        side = (planes[k, 0] * source[0] + planes[k, 1] * source[1] + planes[k, 2] * source[2]) + planes[k, 3]
        echo_side = (planes[k, 0] * virtual[0] + planes[k, 1] * virtual[1] + planes[k, 2] * virtual[2]) + planes[k, 3]
        length = 0.0
        for axis in range(3):
            in_a[axis] = source[axis] - 2.0 * side * planes[k, axis]
            normal[axis] = virtual[axis] - in_a[axis]
            length += normal[axis] * normal[axis]
        length = max(np.sqrt(length), 1e-12)
        # the loudspeaker mirrored in the bisector of its image in A and the echo's
        across = 0.0
        for axis in range(3):
            normal[axis] /= length
            across += normal[axis] * (source[axis] - 0.5 * (in_a[axis] + virtual[axis]))
        for axis in range(3):
            pairs[k, 0, axis] = source[axis] - 2.0 * across * normal[axis]
            pairs[k, 1, axis] = virtual[axis] - 2.0 * echo_side * planes[k, axis]
    return pairs
