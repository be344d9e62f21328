"""Completion hypotheses of one object, as signed-distance functions (negative inside) [m].

World frame: z up, support at z = 0. Every function returns `(sdf, (lo, hi))`: a callable on (N, 3)
points and the bounds of its solid. Symmetry is found in 3D and kept only where the views allow it:
a mirror plane sits at the nearest offset whose reflection of the visible surface stays out of
observed free space (farther would invent depth nobody saw), and an axis of revolution is accepted
lying down only when the solid it sweeps rests on the support.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

PRIOR = {"mirror": -0.01, "revolve_lying": -0.0075, "extrusion": -0.003, "cylinder": 0.0025, "superquadric": 0.0025}
"""Per-hypothesis offset of the selection score (× object size; lower is preferred), with the
score's weights calibrated on third-party shapes (`benchmarks/bench_completion.py` on
`scenes/third_party.yaml`, seed 1; the reported set is seed 0)."""

PART_PRIOR = {"mirror": -0.01, "revolve_lying": -0.0075, "mirror_free": -0.005, "cylinder": 0.0025,
              "superquadric": 0.0025}
"""The same for parts (mostly floating completions and plates), which still carve at the free-space
tolerance: the offsets the part track was developed with on the articulated set
(`benchmarks/bench_joints.py`, seed 0), before PRIOR was re-chosen for objects' cavities carved to
`carve_tolerance`."""

TAPERED_SHRINK = 0.5
"""A tapered mirror's footprint: the completion's floor projection drawn halfway to its centroid."""

MAX_MIRROR_VIOLATION = 0.04
"""Fraction of mirrored points allowed in observed free space (noise, mask edges)."""


def with_floor(points: np.ndarray) -> np.ndarray:
    """points (N, 3) and their projections onto the support (2N, 3): the extrusion to z = 0."""
    floor = points.copy()
    floor[:, 2] = 0.0
    return np.concatenate([points, floor])


def with_footprint(points: np.ndarray, shrink: float) -> np.ndarray:
    """points (N, 3) and a footprint on the support under them (2N, 3): their projections to z = 0
    drawn towards their centroid by `shrink` (1: the extrusion; smaller: a round or tapered base)."""
    floor = points.copy()
    centre = points[:, :2].mean(axis=0)
    floor[:, :2] = centre + shrink * (points[:, :2] - centre)
    floor[:, 2] = 0.0
    return np.concatenate([points, floor])


def hull_sdf(points: np.ndarray, max_facets: int = 1500):
    """SDF-like function of the convex hull of points (zero on its surface); None when degenerate.

    A hull of many points has thousands of facets; it is rebuilt from one of its vertices per
    cell of a grid (coarsened until at most max_facets remain) so that evaluating it on a
    marching-cubes grid stays fast. The result lies inside the exact hull, within a fraction of a
    millimetre of it for objects of a few centimetres.
    """
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return None
    cells = 40
    while len(hull.equations) > max_facets and cells >= 4:
        vertices = hull.points[hull.vertices]
        step = float(np.ptp(vertices, axis=0).max()) / cells
        _, first = np.unique(np.floor(vertices / step), axis=0, return_index=True)
        try:
            hull = ConvexHull(vertices[first])
        except (QhullError, ValueError):
            break  # too few cells left for a solid: keep the last hull
        cells = int(cells * 0.7)
    normals = hull.equations[:, :3].T.astype(np.float32)
    offsets = hull.equations[:, 3].astype(np.float32)
    lo, hi = hull.points[hull.vertices].min(axis=0), hull.points[hull.vertices].max(axis=0)

    def sdf(x):
        x = np.asarray(x, np.float32)
        if len(x) == 0:
            return np.zeros(0)
        chunk = max(1, 2_000_000 // len(offsets))  # keep the (chunk, facets) block small
        return np.concatenate([(x[i:i + chunk] @ normals + offsets).max(axis=1)
                               for i in range(0, len(x), chunk)]).astype(np.float64)

    return sdf, (lo, hi)


def reflect(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Reflection of points (N, 3) about the plane x·normal = offset (normal unit)."""
    return points - 2.0 * (points @ normal - offset)[:, None] * normal


def nearest_mirror(points: np.ndarray, normal: np.ndarray, free_space, percentiles=range(30, 101, 5),
                   max_violation: float = MAX_MIRROR_VIOLATION) -> np.ndarray | None:
    """The visible points reflected about the nearest plane x·normal = offset that free space allows.

    normal points away from the cameras: the reflection puts what was seen in front on the unseen
    side. Offsets are tried from the 30th percentile of the points' depth along normal outwards
    (the centre plane of a box whose top is seen lies well inside its visible depth range); the
    first whose reflection lies at most max_violation in observed free space is kept.

    Returns:
        the (N, 3) mirrored points, or None when no offset is consistent with the views.
    """
    depth = points @ normal
    for q in percentiles:
        mirrored = reflect(points, normal, float(np.percentile(depth, q)))
        if free_space is None or np.mean(free_space.margin(mirrored) > 0) <= max_violation:
            return mirrored
    return None


def mirror_candidates(points: np.ndarray, view_dir: np.ndarray, free_space) -> dict[str, np.ndarray]:
    """name → completed point set: mirror about the plane across the view, and about the visible
    footprint's principal axes (one after the other), each at its nearest consistent offset."""
    out = {}
    view = np.array([view_dir[0], view_dir[1], 0.0])
    across = nearest_mirror(points, view, free_space)
    if across is not None:
        out["mirror"] = np.concatenate([points, across])
    # The far visible edge (97th percentile): right for a body seen from the side, whose visible
    # depth is half of it; twice too deep for one whose top is seen. The score decides.
    far = nearest_mirror(points, view, free_space, percentiles=(97,))
    if far is not None and (across is None or not np.allclose(far, across)):
        out["mirror_far"] = np.concatenate([points, far])
    _, _, yaw = footprint_rectangle(points[:, :2])
    completed = points
    for angle in (yaw, yaw + np.pi / 2):
        normal = np.array([np.cos(angle), np.sin(angle), 0.0])
        if abs(normal @ view) < 0.25:  # a plane along the view reflects seen onto seen
            continue
        normal *= np.sign(normal @ view)
        mirrored = nearest_mirror(completed, normal, free_space)
        if mirrored is not None:
            completed = np.concatenate([completed, mirrored])
    if len(completed) > len(points):
        out["mirror_axes"] = completed
    return out


def fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Algebraic (Kåsa) circle fit. Returns centre (2,), radius, RMS residual [m]."""
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    b = (xy**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    centre = sol[:2]
    radius = float(np.sqrt(max(sol[2] + centre @ centre, 1e-12)))
    resid = float(np.sqrt(np.mean((np.linalg.norm(xy - centre, axis=1) - radius) ** 2)))
    return centre, radius, resid


def revolve_sdf(points: np.ndarray, origin: np.ndarray, axis: np.ndarray, bins: int = 24, t_lo: float | None = None):
    """Solid of revolution about the line origin + t·axis (axis unit): radius(t) from the points
    (95th percentile per bin, smoothed), capped at the points' extent along the axis (from t_lo
    when given: 0 for an upright axis from the support, whose base nobody sees)."""
    rel = points - origin
    t = rel @ axis
    r = np.linalg.norm(rel - t[:, None] * axis, axis=1)
    t_hi = float(np.percentile(t, 99.5))
    t_lo = float(np.percentile(t, 0.5)) if t_lo is None else t_lo
    if t_hi - t_lo < 1e-4:
        return None
    edges = np.linspace(t_lo, t_hi, bins + 1)
    mids = 0.5 * (edges[:-1] + edges[1:])
    radii = np.full(bins, np.nan)
    for i in range(bins):
        sel = (t >= edges[i]) & (t < edges[i + 1])
        if sel.sum() >= 3:
            radii[i] = np.percentile(r[sel], 95)
    ok = ~np.isnan(radii)
    if ok.sum() < 2:
        return None
    radii = np.interp(mids, mids[ok], radii[ok])
    radii = np.convolve(np.pad(radii, 1, mode="edge"), np.ones(3) / 3, mode="valid")
    rmax = float(radii.max())

    def sdf(x):
        rel_x = x - origin
        tx = rel_x @ axis
        rx = np.linalg.norm(rel_x - tx[:, None] * axis, axis=1)
        return np.maximum.reduce([rx - np.interp(tx, mids, radii), tx - t_hi, t_lo - tx])

    ends = np.stack([origin + t_lo * axis, origin + t_hi * axis])
    lo, hi = ends.min(axis=0) - rmax, ends.max(axis=0) + rmax
    lo[2] = max(lo[2], 0.0)
    return sdf, (lo, hi)


def lying_axis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    """A horizontal axis of revolution for a shape lying on the support (a bottle on its side).

    The axis runs along the points' principal horizontal direction; a circle fitted across it must
    touch the support (centre height ≈ radius), else None.

    Returns:
        origin (3,), unit axis (3,), radius [m].
    """
    xy = points[:, :2] - points[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    axis = np.array([vt[0, 0], vt[0, 1], 0.0])
    side = np.array([-axis[1], axis[0], 0.0])
    across = np.column_stack([points @ side, points[:, 2]])
    (w0, z0), radius, resid = fit_circle(across)
    if not np.isfinite(radius) or abs(z0 - radius) > 0.3 * radius or resid > 0.1 * radius:
        return None
    length = float(np.ptp(points @ axis))
    if length < 1.2 * radius:  # shorter than ~half its diameter: a disc, not a lying solid of revolution
        return None
    return side * w0 + np.array([0.0, 0.0, z0]), axis, radius


def cylinder_sdf(centre: np.ndarray, radius: float, top: float):
    def sdf(x):
        return np.maximum(np.linalg.norm(x[:, :2] - centre, axis=1) - radius, x[:, 2] - top)

    lo = np.array([centre[0] - radius, centre[1] - radius, 0.0])
    hi = np.array([centre[0] + radius, centre[1] + radius, top])
    return sdf, (lo, hi)


def footprint_rectangle(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Minimum-area rectangle: centre (2,), size (2,), yaw [rad]."""
    import cv2

    (cx, cy), (w, h), angle = cv2.minAreaRect(xy.astype(np.float32))
    return np.array([cx, cy]), np.array([max(w, 1e-3), max(h, 1e-3)]), float(np.deg2rad(angle))


def box_sdf(centre: np.ndarray, size: np.ndarray, yaw: float, top: float, exponent: float | None = None):
    """Box (or, with exponent, a superquadric-like rounded box: |x/a|^e + |y/b|^e <= 1) on the support."""
    c, s = np.cos(yaw), np.sin(yaw)
    half = size / 2.0

    def sdf(x):
        local = x[:, :2] - centre
        u = local @ np.array([c, s])
        v = local @ np.array([-s, c])
        if exponent is None:
            lateral = np.maximum(np.abs(u) - half[0], np.abs(v) - half[1])
        else:
            norm = (np.abs(u / half[0]) ** exponent + np.abs(v / half[1]) ** exponent) ** (1.0 / exponent)
            lateral = (norm - 1.0) * half.min()
        return np.maximum(lateral, x[:, 2] - top)

    reach = float(np.linalg.norm(half))
    lo = np.array([centre[0] - reach, centre[1] - reach, 0.0])
    hi = np.array([centre[0] + reach, centre[1] + reach, top])
    return sdf, (lo, hi)


def candidate_sdfs(points: np.ndarray, view_dir: np.ndarray, free_space=None) -> dict:
    """name → (sdf, (lo, hi)) for every completion that can be formed from these points.

    Args:
        points: (N, 3) fused object points, world frame [m].
        view_dir: (2,) unit horizontal viewing direction (camera → object).
        free_space: a FreeSpace (or None: nothing rules a mirror plane out, each sits at the
            30th percentile of the visible depth).
    """
    top = float(np.percentile(points[:, 2], 99.5))
    cands = {}
    extrusion = hull_sdf(with_floor(points))
    if extrusion:
        cands["extrusion"] = extrusion
    mirrors = mirror_candidates(points, view_dir, free_space)
    for name, completed in mirrors.items():
        # the far plane only with its footprint on the support (floating, it overgrows flat objects);
        # the others extruded to the support, floating, or on a narrower footprint (a round base)
        variants = ((("", with_floor(completed)),) if name == "mirror_far"
                    else (("", with_floor(completed)), ("_free", completed),
                          ("_tapered", with_footprint(completed, TAPERED_SHRINK))))
        for suffix, cloud in variants:
            sdf = hull_sdf(cloud)
            if sdf:
                cands[name + suffix] = sdf
    lateral = float(np.ptp(points[:, :2] @ np.array([-view_dir[1], view_dir[0]])))
    centre, radius, _ = fit_circle(points[:, :2])
    # A circle fit on a flat face runs off to a huge radius: keep only plausible axes.
    if radius < 1.5 * max(lateral, 1e-3) and np.isfinite(centre).all():
        rev = revolve_sdf(points, np.array([centre[0], centre[1], 0.0]), np.array([0.0, 0.0, 1.0]), t_lo=0.0)
        if rev:
            cands["revolve"] = rev
        r_cyl = float(np.percentile(np.linalg.norm(points[:, :2] - centre, axis=1), 90))
        cands["cylinder"] = cylinder_sdf(centre, r_cyl, top)
    lying = lying_axis(points)
    if lying is not None:
        rev = revolve_sdf(points, lying[0], lying[1])
        if rev:
            cands["revolve_lying"] = rev
    completed = mirrors.get("mirror_axes", mirrors.get("mirror", points))
    rect_c, rect_size, yaw = footprint_rectangle(completed[:, :2])
    cands["box"] = box_sdf(rect_c, rect_size, yaw, top)
    cands["superquadric"] = box_sdf(rect_c, rect_size, yaw, top, exponent=4.0)
    return cands
