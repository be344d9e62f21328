"""Joints of parts: taken from capture.json or estimated from the parent's and the part's shapes, and
the parent's collision volume opened where its parts move.

Estimation (world frame, z up) looks at where the part sits on its parent's box (vertical sides
turned as the parent's seen walls face, its extent from the parent's mesh, cut back to where the
parent was seen on the sides the part stands out of, where that face of it was seen):
- on the top face (or wholly above the top): a lid, hinged about the edge of the lid that stays on
  the top face;
- on a side face, a standing slab (a plate, not a strip) that is very thin, turned away from the
  face, or flush with it and not reaching into the parent, and not square to the face while
  standing clear of it: a door, hinged about its vertical edge nearer the face (an opened part's
  pivot carried onto the face, as its hinged end is often unseen);
- otherwise a drawer, sliding along the face's outward normal.
A hinge's value is the angle between the part and the face, a slide's how far the part stands out
of the face; ranges are [0, 120°] for hinges and [0, ¾ of the drawer's depth] for slides (standard
3/4-extension runners; the parent's depth, its back where the views saw its back wall inside it,
less that wall and the drawer's front), widened to the observed value when it lies beyond.

A drawer's body is modelled, not completed (drawer_body): its seen front and an open tray behind it
reaching back to the parent's back wall (seen_back).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from real2sim.geometry.pointmap import FLATNESS, PLATE_THICKNESS, plate_thickness, principal_axes
from real2sim.geometry.sim3 import frame_on_axis, transform_points
from real2sim.manifest import Joint
from real2sim.scene import Scene, SceneObject

HINGE_LIMIT = float(np.radians(120.0))
"""Upper limit of an estimated hinge [rad]: doors and lids open at most about this far."""
SLIDE_EXTENSION = 0.75
"""An estimated slide's travel as a fraction of its drawer's depth (the parent's along it, less the
back wall and the drawer's front)."""
SLAB_RATIO = 0.35
"""A part whose thinnest extent is below this fraction of its middle one is a slab (door, lid)."""
TURNED_DEG = 12.0
"""A slab turned further than this from its face [deg] is an opened door."""
STANDS_CLEAR = 0.02
"""A plate square to its face whose nearest points stand further out than this [m] is a drawer's front."""
ABOVE_TOP = 0.01
"""A part whose lowest point lies at most this far [m] below its parent's top (or above it) is on the top."""
INNER_WALL = (0.05, 30, 15.0)
"""An inner back wall seen through an opening: at least this far [m] behind the parent's seen front,
at least this many seen points on one 5 mm level, their normals within this angle [deg] of the slide's."""


@dataclasses.dataclass(frozen=True)
class ParentBox:
    """The parent's box in the world: centre (3,), axes (3, 3) (columns: two horizontal, z), half (3,) [m]."""

    centre: np.ndarray
    axes: np.ndarray
    half: np.ndarray

    @classmethod
    def of(cls, points: np.ndarray, mesh: trimesh.Trimesh | None = None, yaw: float | None = None) -> ParentBox:
        """The box of points; its yaw as given, else from the mesh's walls (the area-weighted mode of
        their horizontal normals' direction, modulo 90°) when given, else the smallest footprint rectangle."""
        if yaw is None and mesh is not None:
            yaw = _wall_yaw(mesh)
        if yaw is None:
            T2, _ = trimesh.bounds.oriented_bounds_2D(points[:, :2])
            R2 = np.linalg.inv(T2)[:2, :2]
        else:
            R2 = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        uv = points[:, :2] @ R2
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        axes = np.eye(3)
        axes[:2, :2] = R2
        z_lo, z_hi = float(points[:, 2].min()), float(points[:, 2].max())
        centre_xy = R2 @ ((lo + hi) / 2)
        centre = np.array([centre_xy[0], centre_xy[1], (z_lo + z_hi) / 2])
        return cls(centre, axes, np.array([(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, (z_hi - z_lo) / 2]))

    @classmethod
    def of_parent(cls, parent: SceneObject, part: SceneObject | None = None) -> ParentBox:
        """The parent's box: its yaw from the walls of its seen points where they show walls (a
        completion mirrored across the view can be 10–25° off them: its box is turned onto them about
        its centre, as the box of a turned completion in the seen yaw is too large), and on
        each seen side the part stands out of, cut back to where the parent was seen (a completion
        grows into the space a drawer pulled out of it hides)."""
        seen = _finite_seen(parent)
        if seen is None or len(seen) < 100:
            return cls.of(world_vertices(parent), world_mesh(parent))
        mesh = world_mesh(parent)
        box = cls.of(mesh.vertices, mesh)
        yaw = _seen_wall_yaw(_seen_normals(seen))
        if yaw is not None:  # the completion's box turned onto the seen walls about its centre
            mesh_yaw = float(np.arctan2(box.axes[1, 0], box.axes[0, 0]))
            turn = np.mod(yaw - mesh_yaw + np.pi / 4, np.pi / 2) - np.pi / 4
            T = trimesh.transformations.rotation_matrix(turn, [0.0, 0.0, 1.0], box.centre)
            box = cls.of(transform_points(T, mesh.vertices), yaw=yaw)
        if part is None:
            return box
        reach = part.observed if part.observed is not None and len(part.observed) >= 50 else world_vertices(part)
        reach = reach[np.isfinite(reach).all(axis=1)]
        return box.cut_back(seen, reach) if len(reach) else box

    def cut_back(self, seen: np.ndarray, part: np.ndarray, clear: float = 0.01, level: float = 0.01,
                 cover: float = 0.5) -> ParentBox:
        """The box with each side the part's points (K, 3) stand out of by more than `clear` [m] beyond
        the parent's seen points (N, 3) moved back onto those (their 99.5th percentile), where that
        face of the parent was seen: its seen points within `level` [m] of that level span at least
        `cover` of the face's width and height (an unseen back says nothing of where the box ends).
        The edges of the neighbouring faces, if seen, count too (counting only points whose normal
        faces the face, within 30°, dropped a cabinet's thin front frame and moved hinges)."""
        u, v = self.local(seen), self.local(part)
        lo, hi = -self.half.copy(), self.half.copy()
        for i in (0, 1):
            other = 1 - i
            for sign in (1.0, -1.0):
                top = float(np.percentile(sign * u[:, i], 99.5))
                if not 0.0 < top < self.half[i] or float(np.percentile(sign * v[:, i], 90)) <= top + clear:
                    continue
                face = u[sign * u[:, i] >= top - level]
                if len(face) < 20 or (np.ptp(face[:, other]) < cover * 2 * self.half[other]
                                      or np.ptp(face[:, 2]) < cover * 2 * self.half[2]):
                    continue
                if sign > 0:
                    hi[i] = top
                else:
                    lo[i] = -top
        if np.any(hi - lo < 2 * clear):
            return self
        return type(self)(self.centre + self.axes @ ((lo + hi) / 2), self.axes, (hi - lo) / 2)

    def local(self, points: np.ndarray) -> np.ndarray:
        return (points - self.centre) @ self.axes

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N,) how deep each point lies inside the box [m] (0 outside)."""
        return np.clip((self.half - np.abs(self.local(points))).min(axis=1), 0.0, None)

    def outside(self, points: np.ndarray) -> np.ndarray:
        """(N,) how far each point lies outside the box [m] (0 inside)."""
        excess = np.abs(self.local(points)) - self.half
        return np.linalg.norm(np.clip(excess, 0.0, None), axis=1)


def _wall_yaw(mesh: trimesh.Trimesh, bins: int = 90) -> float | None:
    """The yaw [rad, in [0, π/2)] most of the mesh's wall area faces (None: no walls)."""
    normals, areas = mesh.face_normals, mesh.area_faces
    walls = np.abs(normals[:, 2]) < 0.3
    if not walls.any() or areas[walls].sum() <= 0:
        return None
    return _yaw_mode(normals[walls], areas[walls], bins)


def _yaw_mode(normals: np.ndarray, weights: np.ndarray, bins: int) -> float:
    """The weighted mode [rad, in [0, π/2)] of the directions of horizontal-ish normals (N, 3) modulo 90°."""
    angle = np.mod(np.arctan2(normals[:, 1], normals[:, 0]), np.pi / 2)
    histogram, edges = np.histogram(angle, bins=bins, range=(0, np.pi / 2), weights=weights)
    smooth = histogram + np.roll(histogram, 1) + np.roll(histogram, -1)  # circular: 0 and 90° are one
    k = int(np.argmax(smooth))
    mode = (edges[k] + edges[k + 1]) / 2
    # refined within the mode's three bins: the bin width (1°) would tilt a drawer's tray into its walls
    offset = np.mod(angle - mode + np.pi / 4, np.pi / 2) - np.pi / 4
    near = np.abs(offset) <= 1.5 * (np.pi / 2) / bins
    return float(np.mod(mode + np.average(offset[near], weights=weights[near]), np.pi / 2))


def _seen_normals(points: np.ndarray, neighbours: int = 20) -> np.ndarray:
    """(N, 3) unit normals (sign arbitrary) of seen points (N, 3): the plane of each one's
    `neighbours` nearest points."""
    from scipy.spatial import cKDTree

    _, index = cKDTree(points).query(points, k=min(neighbours, len(points)))
    local = points[index] - points[index].mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
    return vectors[:, :, 0]  # the smallest spread's direction


def _seen_wall_yaw(normals: np.ndarray, bins: int = 90, min_walls: int = 50, min_share: float = 0.1) -> float | None:
    """The yaw [rad, in [0, π/2)] most seen wall points face, from their normals (N, 3); None with
    fewer than `min_walls` on walls or no clear mode (under `min_share` of them within 1.5° of it:
    a round or irregular parent has no walls to go by)."""
    walls = np.abs(normals[:, 2]) < 0.3
    if walls.sum() < min_walls:
        return None
    yaw = _yaw_mode(normals[walls], np.ones(int(walls.sum())), bins)
    offset = np.mod(np.arctan2(normals[walls, 1], normals[walls, 0]) - yaw + np.pi / 4, np.pi / 2) - np.pi / 4
    return yaw if float(np.mean(np.abs(offset) <= np.radians(1.5))) >= min_share else None


def world_mesh(obj: SceneObject) -> trimesh.Trimesh:
    return trimesh.Trimesh(world_vertices(obj), obj.visual.faces, process=False)


def world_vertices(obj: SceneObject) -> np.ndarray:
    return transform_points(obj.T_world_body, obj.visual.vertices)


def _to_body(T_world_body: np.ndarray, axis_world: np.ndarray, pos_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R, t = T_world_body[:3, :3], T_world_body[:3, 3]
    return R.T @ axis_world, R.T @ (pos_world - t)


def _face(box: ParentBox, points: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """(axis index, outward normal, a point of the face) of the box face the part's centroid lies
    furthest beyond (the four sides and the top: nothing hangs under a parent standing on the
    support). Measured on the articulated synthetic set, this beats the face the part's points reach
    furthest (91.7 % against 85.4 % of types right), whose reconstructions stick out sideways; it
    takes a closed drawer just under a tall cabinet's top for a lid. A part lying wholly above the
    top (to within ABOVE_TOP; a lid over a box whose front alone was seen, completed as a thin slab)
    is on the top face."""
    u = box.local(points)
    faces = [(i, s) for i in (0, 1) for s in (1.0, -1.0)] + [(2, 1.0)]
    i, s = max(faces, key=lambda f: float((f[1] * u[:, f[0]]).mean()) - box.half[f[0]])
    if float(u[:, 2].min()) >= box.half[2] - ABOVE_TOP:
        i, s = 2, 1.0
    normal = s * box.axes[:, i]
    return i, normal, box.centre + normal * box.half[i]


def estimate_joint(parent: SceneObject, part: SceneObject, joint_type: str | None = None) -> Joint:
    """The joint of `part` on `parent` from their reconstructed shapes and poses (parent body frame);
    of `joint_type` ("hinge", "slide") when given, else of the type the geometry suggests."""
    Q = world_vertices(part)
    box = ParentBox.of_parent(parent, part)
    face_axis, normal, face_point = _face(box, Q)
    T_obb, extents = trimesh.bounds.oriented_bounds(Q)
    order = np.argsort(extents)
    axes = np.linalg.inv(T_obb)[:3, :3][:, order]  # columns: thinnest, middle, longest
    extents = extents[order]
    slab = extents[0] < SLAB_RATIO * extents[1]
    seen = part.observed if part.observed is not None and len(part.observed) >= 50 else None
    if seen is not None:  # what was seen decides between plate and box: a completion can fatten a door
        spread, directions = principal_axes(seen)
        if spread[0] < FLATNESS * spread[1]:  # one flat face seen (as the reconstructor's plate test)
            axes = _with_thin_axis(axes, directions[:, 0])
            slab, plate_thickness = True, min(extents[0], 4 * spread[0] + 0.004)
            extents = np.array([plate_thickness, extents[1], extents[2]])
    thickness = float(np.ptp(Q @ axes[:, 0]))  # the part's own, along its thin axis (the hinge's offset)
    turned = np.degrees(np.arccos(min(1.0, abs(float(axes[:, 0] @ normal)))))
    behind = max(0.0, -float(((Q - face_point) @ normal).min()))  # how deep it reaches into the parent
    upright = abs(float(axes[2, 0])) < 0.5  # a door is a standing slab; a drawer's tray is a lying one
    plate = extents[1] > 0.25 * extents[2]  # not a strip (a drawer's front edge seen through its gap)
    thin = extents[0] < 0.2 * extents[1]  # a plate no drawer's box could be
    # a plate square to the face standing clear of it is a drawer's front pulled out: a door as square
    # to its face is closed, against it (measured from the parent's face as seen where that lies
    # further out than its box's)
    front = float(face_point @ normal)
    if parent.observed is not None and len(parent.observed):
        front = max(front, float(np.percentile(parent.observed @ normal, 99.5)))
    clear = float(np.percentile(Q @ normal, 1)) - front > STANDS_CLEAR and turned < TURNED_DEG
    door = slab and plate and upright and not clear and (
        thin or turned > TURNED_DEG or behind < max(2 * extents[0], 0.15 * box.half[face_axis]))
    if joint_type == "slide" or (joint_type is None and face_axis != 2 and not door):
        return _slide(parent, box, face_axis, normal, face_point, Q, axes)
    return _hinge(parent, box, normal, face_point, Q, axes, np.array([thickness, *extents[1:]]),
                  "lid" if face_axis == 2 else "door")


def _with_thin_axis(axes: np.ndarray, thin: np.ndarray) -> np.ndarray:
    """axes (columns thinnest, middle, longest) turned so that the thinnest is `thin`."""
    a0 = thin / np.linalg.norm(thin)
    a2 = axes[:, 2] - (axes[:, 2] @ a0) * a0
    if np.linalg.norm(a2) < 1e-6:
        a2 = axes[:, 1] - (axes[:, 1] @ a0) * a0
    a2 /= np.linalg.norm(a2)
    return np.column_stack([a0, np.cross(a2, a0), a2])


def _slide(parent: SceneObject, box: ParentBox, face_axis: int, normal: np.ndarray, face_point: np.ndarray,
           Q: np.ndarray, axes: np.ndarray) -> Joint:
    value = max(0.0, float(((Q - face_point) @ normal).max()))  # a closed drawer's front is flush
    front = float(face_point @ normal)
    # the wall's thickness as the drawer's front's (drawer_body)
    wall = plate_thickness(max(float(np.ptp(Q @ _across(normal))), float(np.ptp(Q[:, 2]))))
    back = seen_back(parent, Q, normal, front - 2 * box.half[face_axis], front, wall)
    tray = max(front - back - 2 * wall, 0.5 * (front - back))  # less the back wall and the drawer's front
    travel = max(value, SLIDE_EXTENSION * tray)
    aligned = float(np.abs(axes.T @ normal).max())  # 1: the part's box is square to the face
    axis, pos = _to_body(parent.T_world_body, normal, Q.mean(axis=0))
    return Joint("slide", axis, pos, (0.0, travel), value, "estimated", round(aligned, 3), "drawer")


def seen_back(parent: SceneObject, part_seen: np.ndarray, normal: np.ndarray, back: float, front: float,
              wall: float) -> float:
    """The level along `normal` (world, the outward normal of the face a drawer slides out of) of the
    parent's back [m]: `back` (its completion's), unless an inner back wall was seen through an opening
    in the front (an open door's bay, a drawer's): the deepest wall square to the slide, well behind
    the seen front, with the front (the parent's or the drawer's, `part_seen` (K, 3)) seen above it
    across its width, and below it unless it stops short of the parent's bottom (a plinth's or a
    knee hole's recess, open to the floor, or a set-back upper part is not one; a knee hole's panel
    that stops short of the floor would be), less a wall's thickness `wall` [m]; only where that
    leaves the drawer (its face at `front` [m]) at least two walls deep and the completion's back
    more than two walls further; or, where the deepest wall seen is the parent's outer back seen from
    behind (_outer_back), that wall. A cabinet seen from the front, completed by mirroring what was
    seen across the view, can end far behind the back wall seen inside it (60 cm behind its front,
    not 20, in one scene)."""
    seen = _finite_seen(parent)
    if seen is None or len(seen) < 100 or abs(float(normal[2])) > 0.5:  # a side's back, not a top's
        return back
    min_depth, min_points, max_deg = INNER_WALL
    along = seen @ normal
    seen_front = float(np.percentile(along, 99.5))
    square = np.abs(_seen_normals(seen) @ normal) > np.cos(np.radians(max_deg))
    candidates = square & (along < seen_front - min_depth)
    if candidates.sum() < min_points:
        return back
    inner = along[candidates]
    counts, edges = np.histogram(inner, bins=np.arange(inner.min(), inner.max() + 0.01, 0.005))
    front_points, bottom = np.concatenate([seen, part_seen]), float(world_vertices(parent)[:, 2].min())
    for k in np.flatnonzero(counts >= min_points):  # the deepest wall first, not a stray point
        level_points = seen[candidates & (along >= edges[k]) & (along <= edges[k + 1])]
        level = float(np.median(level_points @ normal))
        if _in_opening(front_points, seen_front, normal, level_points, bottom):
            return level - wall if back + 2 * wall < level - wall <= front - 3 * wall else back
        if _outer_back(seen, along, normal, level_points, level, wall):
            return level if back < level <= front - 3 * wall else back
    return back


def _across(normal: np.ndarray) -> np.ndarray:
    """(3,) the horizontal unit direction across a side face of outward `normal` (3,)."""
    across = np.cross([0.0, 0.0, 1.0], normal)
    return across / np.linalg.norm(across)


def _finite_seen(obj: SceneObject) -> np.ndarray | None:
    """The object's seen points (N, 3) [m, world] without non-finite rows; None if it has none."""
    return None if obj.observed is None else obj.observed[np.isfinite(obj.observed).all(axis=1)]


def _outer_back(seen: np.ndarray, along: np.ndarray, normal: np.ndarray, wall_points: np.ndarray, level: float,
                wall: float, cover: float = 0.5) -> bool:
    """Whether a wall's seen points (K, 3), at `level` along `normal` [m], are the parent's outer back,
    seen from behind: no more than 0.5 % of the parent's seen points (N, 3; `along` normal (N,)) lie
    over a wall's thickness `wall` [m] beyond it, and it spans at least `cover` of their width and height."""
    if float(np.percentile(along, 0.5)) < level - wall:
        return False
    across = _across(normal)
    return bool(np.ptp(wall_points @ across) >= cover * np.ptp(seen @ across)
                and np.ptp(wall_points[:, 2]) >= cover * np.ptp(seen[:, 2]))


def _in_opening(front_points: np.ndarray, seen_front: float, normal: np.ndarray, wall_points: np.ndarray,
                bottom: float, reach: float = 0.02, min_points: int = 10) -> bool:
    """Whether a wall's seen points (K, 3) lie in an opening of the parent's front: at least
    `min_points` of the seen points (N, 3) no more than `reach` [m] behind the seen front level, across
    the wall's width, lie above it, and as many below it or it stays more than `reach` above the
    parent's `bottom` [m] (a recess open to the floor has neither)."""
    across = _across(normal)
    lo, hi = np.percentile(wall_points @ across, [10, 90])
    u = front_points @ across
    rim = front_points[(front_points @ normal > seen_front - reach) & (u >= lo) & (u <= hi)]
    z0, z1 = float(wall_points[:, 2].min()), float(wall_points[:, 2].max())
    below = int((rim[:, 2] < z0).sum()) >= min_points or z0 > bottom + reach  # (the rail under it can be hidden)
    return int((rim[:, 2] > z1).sum()) >= min_points and below


def _hinge(parent: SceneObject, box: ParentBox, normal: np.ndarray, face_point: np.ndarray, Q: np.ndarray,
           axes: np.ndarray, extents: np.ndarray, kind: str) -> Joint:
    """A door's or lid's hinge: the part's edge parallel to the face that stays nearest it, on the
    part's inner side (the side that faces the parent when closed)."""
    if kind == "door":
        line = np.array([0.0, 0.0, 1.0])
    else:  # a lid turns about one of its in-plane axes, which stays horizontal; closed, the longer one
        line = axes[:, min((1, 2), key=lambda k: abs(axes[2, k]) - (0.05 if k == 2 else 0.0))]
    line = line - (line @ normal) * normal
    line /= np.linalg.norm(line)
    width_dir = np.cross(axes[:, 0], line)
    width_dir /= np.linalg.norm(width_dir) + 1e-12
    centre = Q.mean(axis=0)
    s = (Q - centre) @ width_dir
    ends = [Q[s <= s.min() + 0.1 * np.ptp(s)], Q[s >= s.max() - 0.1 * np.ptp(s)]]
    if ((ends[1] - face_point) @ normal).mean() < ((ends[0] - face_point) @ normal).mean():
        width_dir, s = -width_dir, -s  # measure from the end nearer the face: the hinged one
    hinge_end = centre + width_dir * s.min()  # on the part's mid-plane, at its hinged edge
    tangent = np.cross(line, normal)
    face_centre = box.centre + normal * (normal @ (face_point - box.centre))
    if tangent @ (face_centre - hinge_end) < 0:
        tangent = -tangent
    angle = float(np.clip(np.arctan2(width_dir @ normal, width_dir @ tangent), 0.0, np.pi))
    inner = -np.cos(angle) * normal + np.sin(angle) * tangent  # closed, the part's face toward the parent
    pivot = hinge_end + inner * extents[0] / 2
    pivot -= normal * min(0.0, float((pivot - face_point) @ normal))  # never inside the parent
    off_face = abs(float((pivot - face_point) @ normal)) / max(float(np.ptp(s)), 1e-6)  # as seen, before the move
    confidence = float(np.clip((1.0 - extents[0] / max(extents[1], 1e-9)) * (1.0 - off_face), 0.0, 1.0))
    pivot = _onto_face(pivot, width_dir, normal, face_point, box)
    axis, pos = _to_body(parent.T_world_body, np.cross(tangent, normal), pivot)
    return Joint("hinge", axis, pos, (0.0, max(HINGE_LIMIT, angle)), angle, "estimated", round(confidence, 3), kind)


OPEN_DEG = 20.0
"""A hinged part turned further than this from its face [deg] has its hinge moved onto the face."""
FACE_MARGIN = 0.01
"""A hinge moved onto the face stays within this far [m] of the face's edges."""


def _onto_face(pivot: np.ndarray, width_dir: np.ndarray, normal: np.ndarray, face_point: np.ndarray,
               box: ParentBox) -> np.ndarray:
    """An opened part's pivot carried back along the part's plane (width_dir: from the hinged edge to
    the free one) onto the parent's face: a hinge sits on the face, and the part's end nearest it is
    often unseen (occluded, or cut off by the parent at the edge), which left pivots centimetres out.
    The move stops at the face's edges (FACE_MARGIN beyond them): a part seen at a grazing angle
    would otherwise be carried past the parent's side."""
    outward = float(width_dir @ normal)
    out = float((pivot - face_point) @ normal)
    if outward < np.sin(np.radians(OPEN_DEG)) or out <= 0.0:
        return pivot
    moved = box.local(pivot - width_dir * (out / outward))
    across = np.abs(box.axes.T @ normal) < 0.9  # the box axes along the face
    moved[across] = np.clip(moved[across], -box.half[across] - FACE_MARGIN, box.half[across] + FACE_MARGIN)
    return box.centre + box.axes @ moved


def given_joint(hint: dict, parent: SceneObject, part: SceneObject, T_world_capture: np.ndarray,
                estimate: Joint | None) -> Joint:
    """capture.json's joint (axis and pos in the capture frame, the frame of the camera poses) in the
    parent's body frame; a missing pos, range or value comes from the estimate or the geometry."""
    axis_world = T_world_capture[:3, :3] @ np.asarray(hint["axis"], float)
    axis_world /= np.linalg.norm(axis_world)
    axis = parent.T_world_body[:3, :3].T @ axis_world
    cos_20 = np.cos(np.radians(20))
    same_line = estimate is not None and estimate.type == hint["type"] and abs(float(estimate.axis @ axis)) > cos_20
    agrees = same_line and estimate is not None and float(estimate.axis @ axis) > cos_20  # and the same way round
    if "pos" in hint:
        pos_world = T_world_capture[:3, :3] @ np.asarray(hint["pos"], float) + T_world_capture[:3, 3]
    elif same_line and estimate is not None:  # a pivot on nearly this line, whichever way it points
        pos_world = parent.T_world_body[:3, :3] @ estimate.pos + parent.T_world_body[:3, 3]
    else:
        pos_world = world_vertices(part).mean(axis=0)
    axis, pos = _to_body(parent.T_world_body, axis_world, pos_world)
    if "range" in hint:
        low, high = (float(v) for v in hint["range"])
    elif agrees and estimate is not None:
        low, high = estimate.range
    else:
        low, high = (0.0, HINGE_LIMIT) if hint["type"] == "hinge" else (0.0, 0.5 * _size(parent))
    joint = Joint(hint["type"], axis, pos, (low, high), 0.0, "given")
    if "value" in hint:
        value = float(hint["value"])
    elif agrees and estimate is not None:
        value = estimate.value
    else:
        value = closed_state_value(joint, parent, part)
    return dataclasses.replace(joint, value=float(np.clip(value, low, high)))


def _size(obj: SceneObject) -> float:
    return float(np.linalg.norm(np.ptp(obj.visual.vertices, axis=0)))


def closed_state_value(joint: Joint, parent: SceneObject, part: SceneObject, samples: int = 121) -> float:
    """The value in the joint's range whose undoing tucks the part best into its parent's box: a
    drawer closed sticks out least; a door or lid closed lies against the box, neither out nor in."""
    box = ParentBox.of_parent(parent, part)
    T_world_parent = parent.T_world_body
    T_parent_world = np.linalg.inv(T_world_parent)
    Q = world_vertices(part)
    best, best_cost = joint.range[0], np.inf
    for q in np.linspace(joint.range[0], joint.range[1], samples):
        world = transform_points(T_world_parent @ joint.motion(-q) @ T_parent_world, Q)
        cost = float(box.outside(world).mean())
        if joint.type == "hinge":
            cost += float(box.inside(world).mean())
        if cost < best_cost - 1e-6:
            best, best_cost = float(q), cost
    return best


def resolve_joints(scene: Scene, use_capture: bool = True) -> dict[str, str]:
    """Set `joint` of every part: None where the capture says "fixed" or the part is static, the
    capture's joint where it gives one (type and axis), else the estimate (of the type the capture
    names, with any range or value it gives); each with its dynamics and its value in its range.
    Without use_capture every joint is estimated.

    Returns:
        part key → why it was welded instead (its joint could not be made); the rest are unaffected.
    """
    welded = {}
    for part in scene.objects:
        parent = scene.parent_of(part)
        part.joint = None
        if parent is None or part.static:
            continue
        try:
            joint = _resolve(part, parent, scene.T_world_capture, use_capture)
            if joint is not None:
                joint = dataclasses.replace(joint, value=float(np.clip(joint.value, *joint.range)))
                part.joint = with_dynamics(joint, parent, part)
        except Exception as exc:  # one part's geometry (a degenerate mesh) never sinks the scene
            welded[part.key] = f"joint estimation failed ({type(exc).__name__}: {exc}); welded to its parent"
    return welded


def _resolve(part: SceneObject, parent: SceneObject, T_world_capture: np.ndarray, use_capture: bool) -> Joint | None:
    hint = part.joint_hint if use_capture else "auto"
    if hint == "fixed" or (isinstance(hint, dict) and hint.get("type") == "fixed"):
        return None
    if not isinstance(hint, dict):  # "auto" or nothing
        return estimate_joint(parent, part)
    complete = {"type", "axis", "pos", "range", "value"} <= set(hint)
    estimate = None if complete else estimate_joint(parent, part, hint.get("type"))
    if "axis" in hint and "type" in hint:
        return given_joint(hint, parent, part, T_world_capture, estimate)
    assert estimate is not None
    if "range" in hint:
        low, high = (float(v) for v in hint["range"])
        estimate = dataclasses.replace(estimate, range=(low, high))
    if "value" in hint:
        estimate = dataclasses.replace(estimate, value=float(hint["value"]))
    return estimate


def with_dynamics(joint: Joint, parent: SceneObject, part: SceneObject, samples: int = 25) -> Joint:
    """The joint with damping (a 0.5 s time constant), armature (a tenth of the moving inertia) and
    frictionloss: 1.5 × the largest gravity load over its range, so the part stays where it was seen
    (a lid holds open like a friction hinge), at least 2 % of the part's weight (× 1 m for a hinge)."""
    g = 9.81
    T_parent_part = np.linalg.inv(parent.T_world_body) @ part.T_world_body
    com = T_parent_part[:3, :3] @ part.mass.com + T_parent_part[:3, 3]  # parent body frame
    R_world_parent = parent.T_world_body[:3, :3]
    weight = R_world_parent.T @ np.array([0.0, 0.0, -part.mass.mass * g])  # the force in the parent frame
    axis = joint.axis / np.linalg.norm(joint.axis)
    if joint.type == "slide":
        inertia = part.mass.mass
        load = abs(float(weight @ axis))
    else:
        r = com - joint.pos
        r_perp = r - (r @ axis) * axis
        inertia = float(axis @ T_parent_part[:3, :3] @ part.mass.inertia @ T_parent_part[:3, :3].T @ axis
                        + part.mass.mass * r_perp @ r_perp)
        load = 0.0
        for q in np.linspace(joint.range[0], joint.range[1], samples):
            moved = joint.motion(q - joint.value)
            lever = moved[:3, :3] @ com + moved[:3, 3] - joint.pos
            load = max(load, abs(float(np.cross(lever, weight) @ axis)))
    floor = 0.02 * part.mass.mass * g
    return dataclasses.replace(joint, damping=round(2.0 * inertia, 6), armature=round(0.1 * inertia, 6),
                               frictionloss=round(max(1.5 * load, floor), 6))


DRAWER_WALL = (0.6, 0.003)
"""A drawer tray's walls and bottom: this fraction of the front's thickness, at least this [m]."""
DRAWER_AXIS_DEG = 20.0
"""A slide modelled as a drawer runs within this angle [deg] of the horizontal."""


@dataclasses.dataclass(frozen=True)
class DrawerBody:
    """A drawer as its parent lets it be, world frame: `front`, the box of the part kept (its front
    panel and what stands out of it, a handle), and `walls`, the open tray behind it (bottom, two
    sides, back: four boxes) reaching back to the parent's back wall."""

    front: trimesh.Trimesh
    walls: list[trimesh.Trimesh]


def _front_level(along: np.ndarray, step: float = 0.002) -> float:
    """The outer face of a drawer's front along its slide axis [m], from the seen points' positions
    along it (N,): the outermost 2 mm level holding at least half as many as the fullest level, so
    that a handle, standing out with little area, is not taken for the front."""
    top = float(along.max())
    counts, edges = np.histogram(along, bins=np.arange(top - 0.1, top + step, step))
    return float(edges[1:][counts >= 0.5 * counts.max()].max())


def drawer_body(parent: SceneObject, part: SceneObject) -> DrawerBody | None:
    """The body of a drawer (a slide out of a side of its parent), whatever its opening: its front
    where the views put it, as wide and tall as the part's front (within the parent's walls), and
    the tray behind it, which no view sees in a closed drawer and a completion cannot know, its back
    at the parent's back wall when closed (the parent's extent along the slide); None for a hinge, a
    slide estimated as something else, one not horizontal or pointing into the parent, or a part too
    small (a strip, a sliver) to carry one. A given slide along a side (a sliding door) is taken
    for a drawer too."""
    joint = part.joint
    if joint is None or joint.type != "slide" or joint.kind not in ("drawer", ""):
        return None
    n = parent.T_world_body[:3, :3] @ (joint.axis / np.linalg.norm(joint.axis))
    P, Q = world_vertices(parent), world_vertices(part)
    if abs(float(n[2])) > np.sin(np.radians(DRAWER_AXIS_DEG)) or float((Q.mean(axis=0) - P.mean(axis=0)) @ n) <= 0:
        return None  # a drawer slides out of a side, away from its parent's middle
    n = np.array([n[0], n[1], 0.0]) / np.linalg.norm(n[:2])
    u = _across(n)
    seen = part.observed if part.observed is not None and len(part.observed) >= 50 else Q
    outer = _front_level(seen @ n)
    near = Q[np.abs(Q @ n - outer) <= PLATE_THICKNESS[1]]  # the part's front panel, completed
    if len(near) < 4:
        return None
    front = plate_thickness(max(float(np.ptp(near @ u)), float(np.ptp(near[:, 2]))))  # and the parent's walls'
    wall = max(DRAWER_WALL[0] * front, DRAWER_WALL[1])
    # within the parent's walls (its extent less a wall's thickness), its back at the back wall when closed
    across, parent_across = near @ u, P @ u
    u0, u1 = max(float(across.min()), float(parent_across.min()) + front), min(float(across.max()),
                                                                             float(parent_across.max()) - front)
    z0, z1 = max(float(near[:, 2].min()), float(P[:, 2].min()) + front), min(float(near[:, 2].max()),
                                                                             float(P[:, 2].max()) - front)
    end = seen_back(parent, seen, n, float((P @ n).min()), outer - joint.value, front) + front + joint.value
    span = (end, outer - 0.5 * wall)  # into the front panel, however thin it is reconstructed
    if min(u1 - u0, z1 - z0) < 4.0 * wall or span[1] - span[0] < 4.0 * wall:
        return None
    frame = np.column_stack([n, u, [0.0, 0.0, 1.0]])

    def slab(n_range: tuple[float, float], u_range: tuple[float, float], z_range: tuple[float, float]):
        lo, hi = np.array([n_range[0], u_range[0], z_range[0]]), np.array([n_range[1], u_range[1], z_range[1]])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = frame, frame @ ((lo + hi) / 2)
        return trimesh.creation.box(hi - lo, T)

    reach = float((Q @ n).max()) + wall  # what stands out of the front (a handle) stays
    return DrawerBody(slab((outer - front, reach), (u0, u1), (z0, z1)),
                      [slab(span, (u0, u1), (z0, z0 + wall)),  # bottom
                       slab(span, (u0, u0 + wall), (z0, z1)), slab(span, (u1 - wall, u1), (z0, z1)),  # sides
                       slab((end, end + wall), (u0, u1), (z0, z1))])  # back


CUBE_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
"""(8, 3) the corners of the cube [-1, 1]³."""


def _box_corners(points: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the points' oriented bounding box."""
    T, extents = trimesh.bounds.oriented_bounds(points)
    return transform_points(np.linalg.inv(T), CUBE_CORNERS * np.asarray(extents) / 2)


def swept_pieces(parent: SceneObject, part: SceneObject, samples: int = 9) -> list[np.ndarray]:
    """Point sets whose convex hulls cover the space the part (its collision hulls' bounding box)
    passes through over its joint's range, in the parent's body frame ([] without a joint): one for
    a slide, one per step between consecutive samples for a hinge."""
    joint = part.joint
    if joint is None or not part.hulls:
        return []
    T_parent_part = np.linalg.inv(parent.T_world_body) @ part.T_world_body
    corners = _box_corners(np.concatenate([h.vertices for h in part.hulls]))
    def corners_at(q: float) -> np.ndarray:
        return transform_points(joint.motion(q - joint.value) @ T_parent_part, corners)

    values = np.linspace(*joint.range, samples)
    if joint.type == "slide":  # a straight sweep: one piece from one end to the other
        return [np.concatenate([corners_at(q) for q in values])]
    axis = joint.axis / np.linalg.norm(joint.axis)
    pieces = []
    for a, b in zip(values[:-1], values[1:]):
        # each corner's arc from a to b lies within the triangle of its two ends and the meeting point
        # of their tangents: the mid-angle corner pushed out from the axis by 1 / cos(half the step)
        mid = corners_at((a + b) / 2) - joint.pos
        radial = mid - np.outer(mid @ axis, axis)
        tangents = joint.pos + mid + radial * (1.0 / np.cos((b - a) / 2) - 1.0)
        pieces.append(np.concatenate([corners_at(a), corners_at(b), tangents]))
    return pieces


TOUCH_VOLUME = 1e-9
"""A piece overlapping a swept region by less than this [m³] (1 mm³: rounding) does not reach it."""


@dataclasses.dataclass(frozen=True)
class KeepOut:
    """A convex region the parent's collision geometry must leave free: the points x with
    normals @ x <= offsets (normals (K, 3) outward, offsets (K,) [m]); `corners` span it."""

    normals: np.ndarray
    offsets: np.ndarray
    corners: np.ndarray

    @classmethod
    def box_along(cls, points: np.ndarray, axis: np.ndarray, margin: float) -> KeepOut:
        """The box around points with one side along `axis` (a slide's: the part moves along it) and
        the others the smallest rectangle of the points seen along it, grown by margin [m]."""
        a, u, v = frame_on_axis(axis).T
        T2, extent = trimesh.bounds.oriented_bounds_2D(np.column_stack([points @ u, points @ v]))
        R2, c2 = np.linalg.inv(T2)[:2, :2], np.linalg.inv(T2)[:2, 2]
        axes = np.column_stack([a, np.column_stack([u, v]) @ R2[:, 0], np.column_stack([u, v]) @ R2[:, 1]])
        along = points @ a
        centre = a * (along.max() + along.min()) / 2 + np.column_stack([u, v]) @ c2
        half = np.array([np.ptp(along) / 2, extent[0] / 2, extent[1] / 2]) + margin
        normals = np.concatenate([axes.T, -axes.T])
        offsets = normals @ centre + np.concatenate([half, half])
        return cls(normals, offsets, centre + (CUBE_CORNERS * half) @ axes.T)

    @classmethod
    def hull_of(cls, points: np.ndarray, margin: float) -> KeepOut:
        """The convex hull of points (a hinge's step: the part at two angles), grown by margin [m]."""
        hull = trimesh.convex.convex_hull(points)
        planes = np.column_stack([hull.face_normals, np.einsum("ij,ij->i", hull.face_normals, hull.triangles[:, 0])])
        planes = np.unique(np.round(planes, 6), axis=0)  # coplanar faces cut once
        centre = hull.vertices.mean(axis=0)
        away = hull.vertices - centre
        away /= np.linalg.norm(away, axis=1, keepdims=True) + 1e-12
        # the solid (touch test, merging) grown too: each corner pushed out by √3 × margin covers it
        return cls(planes[:, :3], planes[:, 3] + margin, hull.vertices + away * np.sqrt(3) * margin)

    def solid(self):
        import manifold3d

        return manifold3d.Manifold.hull_points(np.asarray(self.corners, np.float64))


def keep_outs(part: SceneObject, pieces: list[np.ndarray], margin: float) -> list[KeepOut]:
    """The regions a part's joint sweeps through (its swept_pieces), which its parent's hulls must
    leave free."""
    if part.joint is None:
        return []
    if part.joint.type == "slide":
        return [KeepOut.box_along(p, part.joint.axis, margin) for p in pieces]
    return [KeepOut.hull_of(p, margin) for p in pieces]


def open_hulls(hulls: list[trimesh.Trimesh], regions: list[KeepOut], max_pieces: int | None = None,
               min_volume: float = 1e-7) -> tuple[list[trimesh.Trimesh], float]:
    """The convex hulls cut so that none reaches into any region: a hull minus a convex region is the
    pieces outside each of its planes in turn (inside the planes before it); slivers are dropped,
    then pieces are merged back where their joint hull stays out of every region, at most 5 % more
    volume, or more where needed to stay within max_pieces. Pieces the regions keep apart can stay
    over that budget: then only the max_pieces largest are kept (the rest are slivers along the cuts:
    on the articulated sets at most 1.3 % of the opened volume within 16 pieces, 5–7 % within 8).
    Returns the pieces and the fraction of the opened volume dropped for the budget."""
    import manifold3d

    pieces = [manifold3d.Manifold.hull_points(np.asarray(h.vertices, np.float64)) for h in hulls]
    solids = [region.solid() for region in regions]
    for region, solid in zip(regions, solids):
        next_pieces = []
        for piece in pieces:
            if (piece ^ solid).volume() <= TOUCH_VOLUME:  # the region does not reach it: keep it whole
                next_pieces.append(piece)
                continue
            remaining = piece
            for normal, offset in zip(region.normals, region.offsets):
                outside = remaining.trim_by_plane(normal.tolist(), float(offset))
                if outside.volume() > min_volume:
                    next_pieces.append(outside)
                remaining = remaining.trim_by_plane((-normal).tolist(), -float(offset))
                if remaining.volume() <= 0:
                    break
        pieces = next_pieces
    pieces = _merge(pieces, solids)
    for slack in (0.1, 0.25, 0.5, 1.0, 3.0):
        if max_pieces is None or len(pieces) <= max_pieces:
            break
        pieces = _merge(pieces, solids, slack)
    dropped = 0.0
    if max_pieces is not None and len(pieces) > max_pieces:
        pieces = sorted(pieces, key=lambda piece: -piece.volume())
        total = sum(piece.volume() for piece in pieces)
        dropped = sum(piece.volume() for piece in pieces[max_pieces:]) / total if total > 0 else 0.0
        pieces = pieces[:max_pieces]
    out = []
    for piece in pieces:
        vertices = np.asarray(piece.to_mesh().vert_properties)[:, :3]
        if len(vertices) >= 4:
            out.append(trimesh.convex.convex_hull(vertices))
    return out, dropped


def _merge(pieces: list, boxes: list, slack: float = 0.05) -> list:
    """Greedily replace two pieces by the hull of both where that hull stays out of every box and adds
    at most `slack` of their volume (the cuts split hulls more than the opening needs). Pairs are tried
    in order, the first that merges first; a pair refused once is not tried again (neither piece has
    changed), so each pass tries only the pairs of the piece it made."""
    import manifold3d

    pieces = list(pieces)
    volumes = [p.volume() for p in pieces]
    refused: set[tuple[int, int]] = set()
    ids = list(range(len(pieces)))  # a piece's identity, new for each merged piece
    next_id = len(pieces)
    merged = True
    while merged and len(pieces) > 1:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                if (ids[i], ids[j]) in refused:
                    continue
                both = manifold3d.Manifold.batch_hull([pieces[i], pieces[j]])
                volume = both.volume()
                if volume > (1 + slack) * (volumes[i] + volumes[j]) or any(
                        (both ^ box).volume() > TOUCH_VOLUME for box in boxes):
                    refused.add((ids[i], ids[j]))
                    continue
                pieces[i], volumes[i], ids[i] = both, volume, next_id
                next_id += 1
                del pieces[j], volumes[j], ids[j]
                merged = True
                break
            if merged:
                break
    return pieces


def carve(mesh: trimesh.Trimesh, pieces: list[np.ndarray]) -> trimesh.Trimesh:
    """mesh minus the union of the convex hulls of `pieces` (manifold3d booleans)."""
    import manifold3d

    solid = manifold3d.Manifold(manifold3d.Mesh(np.asarray(mesh.vertices, np.float32),
                                                np.asarray(mesh.faces, np.uint32)))
    cutter = manifold3d.Manifold.batch_boolean([manifold3d.Manifold.hull_points(np.asarray(p, np.float64))
                                                for p in pieces], manifold3d.OpType.Add)
    out = (solid - cutter).to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)
