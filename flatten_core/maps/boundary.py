"""Boundary conditions of the barycentric map: the real boundary on a circle, or the
paper's dynamic virtual boundary (Algorithm 1, steps 1-7); holes filled with virtual fans.

A patch with holes is no disk, so neither map applies to it as it is. Each hole is filled
while solving, the virtual-node idea applied inside: a virtual vertex near the hole loop's
centroid joined to every loop vertex (:func:`hole_fans`). The filled patch is a disk again
(Tutte and Floater then guarantee an embedding), its fan edges are weighted like the
annulus (the same weighting of their 3D lengths), and the virtual vertices are free: they
are solved for and dropped with the virtual nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flatten_core import errors
from flatten_core.mesh.geometry import edge_lengths

__all__ = [
    "Frame",
    "AugmentedMesh",
    "START_ANGLE_DEG",
    "circle_boundary",
    "fit_frame",
    "virtual_radius",
    "auto_n_v",
    "virtual_boundary",
    "HOLE_LIFT",
    "hole_fans",
    "extended_edges",
    "augmented_edges",
]

#: Angle of the first virtual node, degrees. The paper's worked example (Eq. 15) starts at
#: 225 degrees and runs anticlockwise; Table 1 moves by under 0.02 with other starts.
START_ANGLE_DEG = 225.0


def circle_boundary(vertices: np.ndarray, loop: np.ndarray, radius: float) -> np.ndarray:
    """Place a boundary loop on a circle by arc length (the classic fixed boundary).

    Parameters
    ----------
    vertices : (n, 3) float
    loop : (b,) int
        Boundary vertices in order (anticlockwise seen from the faces' normals).
    radius : float
        Circle radius, input units.

    Returns
    -------
    (b, 2) float64
        Anticlockwise positions, the first vertex at angle 0.
    """
    seg = edge_lengths(vertices, np.stack([loop, np.concatenate([loop[1:], loop[:1]])], axis=1))
    t = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
    angle = 2.0 * np.pi * t
    return radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)


@dataclass(frozen=True)
class Frame:
    """An orthonormal 2D frame in 3D: ``x = origin + a * axes[0] + b * axes[1]``.

    Attributes
    ----------
    origin : (3,) float64
    axes : (2, 3) float64
        In-plane unit axes; the boundary loop runs anticlockwise in them.
    """

    origin: np.ndarray
    axes: np.ndarray

    def to_plane(self, points: np.ndarray) -> np.ndarray:
        """(k, 3) points -> (k, 2) in-plane coordinates."""
        return (points - self.origin) @ self.axes.T

    def to_space(self, coords: np.ndarray) -> np.ndarray:
        """(k, 2) in-plane coordinates -> (k, 3) points on the plane."""
        return self.origin + coords @ self.axes


def _signed_area(p: np.ndarray) -> float:
    """Shoelace area of a closed 2D polygon (positive when anticlockwise)."""
    q = np.concatenate([p[1:], p[:1]])  # (np.roll's rows, without its dispatch)
    return 0.5 * float(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]))


def fit_frame(vertices: np.ndarray, loop: np.ndarray, frame: str = "fitted") -> Frame:
    """The plane that hosts the virtual circle, centred on the boundary loop.

    Parameters
    ----------
    vertices : (n, 3) float
    loop : (b,) int
        Boundary loop in face order.
    frame : {"fitted", "xy"}
        ``fitted``: least-squares plane of the boundary loop (SVD), which follows the
        patch however it is posed. ``xy``: the paper's layout, the plane z = mean boundary
        z with the x and y axes (mirrored in y if the faces point down, so that the map
        keeps their orientation).

    The origin is the centroid of the boundary vertices; the second axis is flipped when
    needed so that the loop runs anticlockwise in the frame.
    """
    p = vertices[loop]
    origin = p.mean(axis=0)
    centred = p - origin
    if frame == "fitted":
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        axes = vt[:2].copy()
    elif frame == "xy":
        axes = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    else:
        raise errors.InvalidOption(f"frame must be 'fitted' or 'xy'; got {frame!r}.")
    if _signed_area(centred @ axes.T) < 0:
        axes[1] = -axes[1]
    return Frame(origin, axes)


def virtual_radius(area: float, radius: str | float) -> float:
    """Radius r_v of the virtual circle (Eq. 8 and its reading in REPRODUCTION.md).

    Parameters
    ----------
    area : float
        Surface area A (Eq. 11), squared input units.
    radius : "default" | "eq8" | float
        ``default``: ``sqrt(2 A / pi)``, a circle of twice the patch's area (0.96 for the
        paper's Surf1, the value its worked example uses). ``eq8``: ``A / pi`` as Eq. 8 is
        printed (not a length, kept for comparison). A number: that radius, input units.
    """
    if radius == "default":
        return float(np.sqrt(2.0 * area / np.pi))
    if radius == "eq8":
        return float(area / np.pi)
    value = float(radius)
    if not np.isfinite(value) or value <= 0:
        raise errors.InvalidOption(f"radius must be positive; got {radius!r}.")
    return value


def auto_n_v(n_vertices: int, n_boundary: int) -> int:
    """Number of virtual nodes for ``n_v="auto"``: ``max(64, n_boundary)``.

    The paper sets n_v "proportional to the node number" and measures 4..64 on patches of
    7..40 vertices, errors falling as n_v grows (Table 1). We take 64, its best measured
    value, as the floor and otherwise one virtual node per boundary vertex: that scales
    with the patch (a boundary grows as the square root of the node count) and keeps the
    annulus strip made of triangles of similar size on both rims. Measured E_S at
    n_v = 16 / 64 / b / 4b (b boundary vertices): mountain (b = 636) 0.46 / 0.38 / 0.16 /
    0.48, three_peaks (b = 141) 0.63 / 0.49 / 0.40 / 0.55, face (b = 96) 0.93 / 0.87 /
    0.84 / 0.97; too many nodes crowd the rim and errors rise again.
    """
    del n_vertices  # the boundary size already carries the scale
    return int(max(64, n_boundary))


@dataclass(frozen=True)
class AugmentedMesh:
    """The patch with its virtual boundary: the surface S* of Algorithm 1, step 4.

    Attributes
    ----------
    vertices : (n + n_v + h, 3) float64
        Original vertices, then the virtual nodes on the circle in 3D, then one virtual
        vertex per hole (:func:`hole_fans`).
    faces : (m + b + n_v + sum b_i, 3) int64
        Original faces, then the annulus strip between boundary loop and virtual polygon,
        then the holes' fans.
    n_original : int
        n, the number of original vertices (the virtual ones follow).
    virtual_uv : (n_v, 2) float64
        Fixed planar positions of the virtual nodes (the K-sided convex polygon of step 7).
    radius : float
        r_v, input units.
    frame : Frame
        The plane of the circle.
    """

    vertices: np.ndarray
    faces: np.ndarray
    n_original: int
    virtual_uv: np.ndarray
    radius: float
    frame: Frame

    @property
    def virtual(self) -> np.ndarray:
        """(n_v,) indices of the virtual nodes (the fixed ones; the holes' are free)."""
        return np.arange(self.n_original, self.n_original + len(self.virtual_uv))


def virtual_boundary(vertices: np.ndarray, faces: np.ndarray, loop: np.ndarray, n_v: int,
                     radius: float, frame: Frame,
                     holes: tuple[np.ndarray, ...] = ()) -> AugmentedMesh:
    """Append n_v virtual nodes on a circle and triangulate the annulus (Algorithm 1, 1-7).

    The nodes sit at equal angles ``360 / n_v`` (Eq. 9) from ``START_ANGLE_DEG`` on the
    circle of radius r_v in ``frame``. The strip between the boundary loop and the
    virtual polygon is built by walking both anticlockwise by polar angle about the
    frame's origin and adding one triangle per step (``b + n_v`` triangles), so every
    original vertex becomes interior and only the virtual nodes are fixed. The polar angles
    of a boundary that is not star-shaped about the origin are made non-decreasing first,
    which keeps the strip a valid annulus (the map stays an embedding); its triangles are
    then merely less even.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    loop : (b,) int
        Boundary loop in face order (anticlockwise in ``frame``).
    n_v : int
        Number of virtual nodes, at least 3.
    radius : float
        r_v, input units.
    frame : Frame
    holes : tuple of (b_i,) int
        The patch's other boundary loops, in face order; each is filled by
        :func:`hole_fans`.
    """
    from flatten_core._assembly import annulus_strip

    if n_v < 3:
        raise errors.InvalidOption(f"n_v must be at least 3; got {n_v}.")
    n = len(vertices)
    start = np.deg2rad(START_ANGLE_DEG)
    theta = start + 2.0 * np.pi * np.arange(n_v) / n_v
    virtual_uv = radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    virtual_xyz = frame.to_space(virtual_uv)

    q = frame.to_plane(vertices[loop])
    phi = np.arctan2(q[:, 1], q[:, 0])
    psi = np.mod(phi - phi[0], 2.0 * np.pi)
    psi[0] = 0.0
    psi = np.maximum.accumulate(psi)
    tau = np.mod(theta - phi[0], 2.0 * np.pi)
    # the strip: walk both by angle, one triangle per step onto the next node (each key
    # the angle of the node a step advances onto; one compiled pass)
    strip = annulus_strip(np.ascontiguousarray(loop, dtype=np.int64), psi, tau, n)
    centres, fans = hole_fans(vertices, holes, n + n_v)
    return AugmentedMesh(
        vertices=np.concatenate([vertices, virtual_xyz, centres]),
        faces=np.concatenate([np.asarray(faces, dtype=np.int64), strip, fans]),
        n_original=n,
        virtual_uv=virtual_uv,
        radius=radius,
        frame=frame,
    )


#: Lift of a hole's virtual vertex off the hole's plane, as a share of the loop's mean
#: distance from its centroid: a fan triangle is then never flat (a centroid on the line
#: of a loop edge, as on a staircase hole cut from a grid, gives mean value weights an
#: angle of 180 degrees); the effect on the maps is in docs/parts.md.
HOLE_LIFT = 0.25


def hole_fans(vertices: np.ndarray, holes: tuple[np.ndarray, ...],
              first: int) -> tuple[np.ndarray, np.ndarray]:
    """Fill each hole with a fan from one virtual vertex near its loop's centroid.

    The vertex sits :data:`HOLE_LIFT` times the loop's mean radius off the centroid,
    along the loop's normal on the faces' side, so that no fan triangle is flat.

    Parameters
    ----------
    vertices : (n, 3) float
    holes : tuple of (b_i,) int
        Hole loops in face order (the surface on their left, the hole on their right).
    first : int
        Index the first hole's virtual vertex gets (the others follow).

    Returns
    -------
    centres : (h, 3) float64
        The virtual vertices, in 3D (their fan edges' lengths and angles give the
        weights, as the annulus's do).
    fans : (sum b_i, 3) int64
        Triangles ``(loop[k + 1], loop[k], centre)``: each loop edge is then shared by a
        real face and a fan face traversing it the other way (consistently oriented).
    """
    centres = np.zeros((len(holes), 3))
    fans = []
    for k, hole in enumerate(holes):
        hole = np.asarray(hole, dtype=np.int64)
        p = np.asarray(vertices, dtype=np.float64)[hole]
        centroid = p.mean(axis=0)
        q = p - centroid
        # the loop runs clockwise seen from the faces' side: its normal points away
        normal = np.cross(q, np.roll(q, -1, axis=0)).sum(axis=0)
        size = float(np.linalg.norm(normal))
        lift = 0.0 if size == 0 else HOLE_LIFT * float(np.linalg.norm(q, axis=1).mean())
        centres[k] = centroid - lift * (normal / size if size else normal)
        fans.append(np.stack([np.roll(hole, -1), hole, np.full(len(hole), first + k)],
                             axis=1))
    return centres, np.concatenate(fans) if fans else np.zeros((0, 3), dtype=np.int64)


def augmented_edges(augmented: AugmentedMesh, edges: np.ndarray) -> np.ndarray:
    """Unique edges of the augmented mesh from the patch's own, without a global sort
    (:func:`extended_edges` of its faces)."""
    return extended_edges(augmented.faces, augmented.n_original, edges)


def extended_edges(faces: np.ndarray, n: int, edges: np.ndarray) -> np.ndarray:
    """Unique edges of faces that extend a patch of ``n`` vertices with virtual ones.

    Parameters
    ----------
    faces : (m + s, 3) int
        The patch's faces, then faces with at least one virtual vertex (index >= n), whose
        edges between two patch vertices are the patch's boundary edges.
    n : int
        Vertices of the patch (the virtual ones follow).
    edges : (k, 2) int
        Unique edges of the patch's faces (``Mesh.edges``).

    Returns
    -------
    (k + k_v, 2) int64
        ``edges``, then the new edges (those touching a virtual vertex: for the virtual
        boundary ``b + 2 n_v``, for each hole ``b_i``), each row ascending.
    """
    from flatten_core._assembly import virtual_edge_pairs

    new = virtual_edge_pairs(np.ascontiguousarray(faces, dtype=np.int64), n)
    return np.concatenate([np.asarray(edges, dtype=np.int64), new])
