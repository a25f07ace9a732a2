"""Design protection: how far the bucket is from the design surface, every tick.

The bucket is sampled where it meets the ground: its cutting edge, a straight line through the
tip across the bucket's width (along the body y axis, the boom foot pin's direction), and its
bottom plate from the tip back to the heel, each at `n_across` points over the width (default
5: both corners, the middle and between). The samples are placed in the body frame and turned
into the site frame with the tick's `BodyFrame`, so a rolled machine tilts the edge sideways and
the corners see the design under them, not only the tip.

For each sample the distance is the Euclidean distance to the nearest point of the TIN (nearest
over triangle faces, edges and vertices), signed by the vertical test: negative when the sample
is below the design surface (over-dig), positive above. The result is the smallest signed
distance over the samples: the deepest over-dig when any sample is below, else the clearance of
the closest sample. Exact when the sample is within `exact_within_m` (default 1 m) of the design
vertically; farther away it is an upper bound that is at most that vertical distance, enough for
a supervisor that acts in the last decimetres. A sample with no design under it (outside the
TIN) is counted in `uncovered` and does not constrain.

How it is meant to be used (docs/product-model.md): the planner keeps the planned bucket path at
clearance >= 0 (it already refuses paths below the design polyline in the boom plane); the
safety supervisor calls `DesignProtection.clearance` each 10 ms tick with the measured pose and
stops the digging motion (Block the valves that move the bucket down/in) when the clearance falls
below its margin, and reports over-dig (clearance < 0) as an event with the depth.

Bucket shape: the bottom plate runs from the tip at the angle phi + pi - bottom_offset_rad in
the boom plane (the direction of `kinematics.tip_angle_rad`) for bottom_length_m. The defaults
(0.65 rad, 0.55 L3) mirror the generic bucket of `daemon.shared.geometry.kinematics`; pass the real
bucket's figures when known.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

import numpy as np

from daemon.shared.product_model.tin import INSIDE_EPS

try:  # the C build of `_clearances_numpy`'s arithmetic (pyproject.toml: optional)
    from daemon.shared.product_model import _native
except ImportError:  # pragma: no cover - a machine without a C compiler at install
    _native = None

DEFAULT_BOTTOM_OFFSET_RAD = 0.65
DEFAULT_BOTTOM_LENGTH_L3 = 0.55


@dataclass(frozen=True)
class Clearance:
    """Signed distance of the bucket to the design [m] (negative: below the design), the
    signed vertical distance of the same sample, which sample it was (index into the samples,
    and its site point), how many samples had no design under them."""

    distance_m: float
    vertical_m: float
    sample: int
    point_xyh: tuple[float, float, float]
    uncovered: int

    @property
    def overdig_m(self) -> float:
        """Depth below the design [m] (0 when above or unknown)."""
        return max(0.0, -self.distance_m) if math.isfinite(self.distance_m) else 0.0


def bucket_samples_body(tip_x_m: float, tip_z_m: float, phi_rad: float, width_m: float, bottom_length_m: float,
                        bottom_offset_rad: float = DEFAULT_BOTTOM_OFFSET_RAD, n_across: int = 5,
                        n_along: int = 3) -> np.ndarray:
    """(n_along * n_across, 3) body-frame points (x, y, z): rows along the bottom from the tip
    (row 0 is the cutting edge) to the heel, columns across the width from y = +w/2 (left) to
    -w/2 (right)."""
    a = phi_rad + math.pi - bottom_offset_rad
    f = np.linspace(0.0, 1.0, n_along) if n_along > 1 else np.zeros(1)
    x = tip_x_m + f * bottom_length_m * math.cos(a)
    z = tip_z_m + f * bottom_length_m * math.sin(a)
    y = np.linspace(0.5 * width_m, -0.5 * width_m, n_across)
    out = np.empty((len(f), len(y), 3))
    out[:, :, 0] = x[:, None]
    out[:, :, 1] = y[None, :]
    out[:, :, 2] = z[:, None]
    return out.reshape(-1, 3)


def cutting_edge_site(frame, tip_x_m: float, tip_z_m: float, width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Site (X, Y, H) of the cutting edge's left and right ends for a body-frame tip: what
    `TerrainGrid.cut_swept_edge` takes, one row per sample of the path."""
    ends = frame.to_site_array(np.array([[tip_x_m, 0.5 * width_m, tip_z_m], [tip_x_m, -0.5 * width_m, tip_z_m]]))
    return ends[0], ends[1]


# The cached patch of the design reaches this far beyond what a query needs (m), so that a
# bucket moving at a few m/s keeps using it for a second or more before it is rebuilt.
PATCH_MARGIN_M = 1.5
# Patches kept: the tick asks about the bucket where it is and where the commanded motion
# (the swing's included) takes it, which can be metres apart; each keeps its own.
PATCHES_KEPT = 4
# Per-triangle figures of a patch, the rows of `_Patch.features` (local coordinates).
_FEATURES = ("ax", "ay", "az", "ux", "uy", "uz", "vx", "vy", "vz", "wx", "wy", "wz", "nx", "ny", "nz",
             "m00", "m01", "m10", "m11", "dhb", "dhc", "uu", "vv", "ww", "x_lo", "x_hi", "y_lo", "y_hi")


def _triangle_features(design, local: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """The figures of `_FEATURES` for the design's triangles `tris`, (len(_FEATURES), len(tris)):
    the arithmetic that depends on a triangle alone (local coordinates)."""
    t = local[design.triangles[tris]]
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    u, v, w = b - a, c - a, c - b
    n = np.cross(u, v)
    n /= np.sqrt((n * n).sum(axis=1))[:, None]
    f = np.empty((len(_FEATURES), len(tris)))
    f[0:3], f[3:6], f[6:9], f[9:12], f[12:15] = a.T, u.T, v.T, w.T, n.T
    f[15], f[16], f[17], f[18] = design.m00[tris], design.m01[tris], design.m10[tris], design.m11[tris]
    f[19], f[20] = design.dhb[tris], design.dhc[tris]
    f[21], f[22], f[23] = (u * u).sum(axis=1), (v * v).sum(axis=1), (w * w).sum(axis=1)
    f[24], f[25] = t[:, :, 0].min(axis=1), t[:, :, 0].max(axis=1)
    f[26], f[27] = t[:, :, 1].min(axis=1), t[:, :, 1].max(axis=1)
    return f


class _Patch:
    """The design's triangles whose index cells touch a plan box, with the arithmetic that
    depends on the triangle alone (`_triangle_features`, done once per triangle): its vertex a,
    its edges a->b, a->c, b->c and their squared lengths, its unit normal, the plan barycentric
    matrix and height steps of the TIN, its plan bounding box. `features` is (len(_FEATURES), K)."""

    __slots__ = ("x_lo", "x_hi", "y_lo", "y_hi", "features")

    def __init__(self, box: tuple[float, float, float, float], features: np.ndarray):
        self.x_lo, self.x_hi, self.y_lo, self.y_hi = box
        self.features = features

    def holds(self, x_lo: float, x_hi: float, y_lo: float, y_hi: float) -> bool:
        return self.x_lo <= x_lo and x_hi <= self.x_hi and self.y_lo <= y_lo and y_hi <= self.y_hi


class DesignProtection:
    """Clearance of the bucket above a design TIN; build once per design and bucket.

    Every query is answered from a patch of the design around the points asked about (the
    triangles that can matter within `exact_within_m`, with their own arithmetic done once),
    rebuilt only when the points leave it: the 10 ms tick asks several times about a bucket
    that moves centimetres between ticks. Not thread-safe: one instance per thread."""

    def __init__(self, design, width_m: float, bottom_length_m: float,
                 bottom_offset_rad: float = DEFAULT_BOTTOM_OFFSET_RAD, n_across: int = 5, n_along: int = 3,
                 exact_within_m: float = 1.0):
        self.design = design
        self.width_m = width_m
        self.bottom_length_m = bottom_length_m
        self.bottom_offset_rad = bottom_offset_rad
        self.n_across, self.n_along = n_across, n_along
        self.exact_within_m = exact_within_m
        pts = design.points_xyh
        ox, oy = design.origin_xy
        self._local = np.column_stack([pts[:, 0] - ox, pts[:, 1] - oy, pts[:, 2]])
        self._patches: list[_Patch] = []  # most recently used first
        self.patches_built = 0
        # every triangle's features (a row each), worked out when a patch first holds it: a
        # patch (every second or so while the bucket moves) is then gathered, not computed
        self._features = np.empty((len(design.triangles), len(_FEATURES)))
        self._known = np.zeros(len(design.triangles), dtype=bool)
        self.use_native = True  # False: numpy even where the C build is there (tests compare both)
        # the samples' layout in the body frame, for `samples_body` at any pose
        f = np.linspace(0.0, 1.0, n_along) if n_along > 1 else np.zeros(1)
        y = np.linspace(0.5 * width_m, -0.5 * width_m, n_across)
        self._along = np.repeat(f * bottom_length_m, n_across)  # distance from the tip along the bottom, per sample
        self._across = np.tile(y, len(f))

    @classmethod
    def from_geometry(cls, design, geometry, **kwargs) -> DesignProtection:
        """From the machine file's geometry (bucket_width_m, bucket_length_m)."""
        return cls(design, geometry.bucket_width_m, DEFAULT_BOTTOM_LENGTH_L3 * geometry.bucket_length_m, **kwargs)

    @property
    def samples(self) -> int:
        """Bucket samples per pose."""
        return self._along.size

    def samples_body(self, tip_x_m: float, tip_z_m: float, phi_rad: float) -> np.ndarray:
        """The bucket's samples (`bucket_samples_body`) for a body-frame tip pose."""
        a = phi_rad + math.pi - self.bottom_offset_rad
        out = np.empty((self._along.size, 3))
        out[:, 0] = tip_x_m + self._along * math.cos(a)
        out[:, 1] = self._across
        out[:, 2] = tip_z_m + self._along * math.sin(a)
        return out

    def clearance(self, frame, tip_x_m: float, tip_z_m: float, phi_rad: float) -> Clearance:
        """Clearance for a body-frame tip pose (`kinematics.forward`) in the tick's frame."""
        return self.clearances([(frame, tip_x_m, tip_z_m, phi_rad)])[0]

    def clearances(self, poses) -> list[Clearance]:
        """Clearances of several poses at once, each (frame, tip_x_m, tip_z_m, phi_rad) as
        `clearance` takes them (a `frames.BodyFrame` and a body-frame tip pose)."""
        ox, oy = self.design.origin_xy
        return [_clearance(r, ox, oy) for r in self._found(poses)]

    def distances(self, poses) -> list[float | None]:
        """The signed distances of `clearances` alone (`Clearance.distance_m`), None where
        there is no design under the bucket: what the tick judges, without the rest."""
        return [r[0] if r[2] >= 0 and math.isfinite(r[0]) else None for r in self._found(poses)]

    def _found(self, poses) -> list[tuple]:
        """`clearances`' query: per pose, (signed_m, vertical_m, sample, uncovered, x, y, h) of
        its lowest sample, local coordinates (the C build's, or its numpy twin's)."""
        rows: list[float] = []
        reach = self.bottom_length_m + 0.5 * self.width_m + self.exact_within_m  # from the tip to any sample, and on
        x_lo = y_lo = math.inf
        x_hi = y_hi = -math.inf
        ox, oy = self.design.origin_xy
        for frame, x, z, phi in poses:
            pin, ex, ey, ez = frame.pin, frame.ex, frame.ey, frame.ez
            tx = pin.x_m + x * ex[0] + z * ez[0] - ox
            ty = pin.y_m + x * ex[1] + z * ez[1] - oy
            # as min() and max() take them (a NaN never wins)
            if tx < x_lo:
                x_lo = tx
            if tx > x_hi:
                x_hi = tx
            if ty < y_lo:
                y_lo = ty
            if ty > y_hi:
                y_hi = ty
            rows += (pin.x_m, pin.y_m, pin.h_m, *ex, *ey, *ez, x, z, phi)
        f = self._patch_for(x_lo - reach, x_hi + reach, y_lo - reach, y_hi + reach).features
        if self.native:
            return _native.pose_clearances(array("d", rows), f, f.shape[1], self._along, self._across, self.bottom_offset_rad,
                                           ox, oy, self.exact_within_m, INSIDE_EPS)
        return _clearances_numpy(self._pose_points(np.array(rows).reshape(-1, 15)), len(poses), f, self.exact_within_m)

    def _pose_points(self, rows: np.ndarray) -> np.ndarray:
        """The samples at each pose of `clearances`' rows, local coordinates (poses * P, 3),
        in the C build's order of arithmetic."""
        a = (rows[:, 14] + math.pi - self.bottom_offset_rad).tolist()
        # libm's cosine and sine, as the C build takes them (numpy's own may differ in the last bit)
        cos_a = np.array([[math.cos(v)] for v in a])
        sin_a = np.array([[math.sin(v)] for v in a])
        bx = rows[:, 12:13] + self._along * cos_a
        by = np.broadcast_to(self._across, bx.shape)
        bz = rows[:, 13:14] + self._along * sin_a
        ox, oy = self.design.origin_xy
        out = np.empty(bx.shape + (3,))
        for c, shift in ((0, ox), (1, oy), (2, 0.0)):
            out[..., c] = rows[:, c:c + 1] + bx * rows[:, 3 + c:4 + c] + by * rows[:, 6 + c:7 + c] + bz * rows[:, 9 + c:10 + c] - shift
        return out.reshape(-1, 3)

    def clearance_site(self, points_xyh: np.ndarray) -> Clearance:
        """Clearance of site points (P, 3): the smallest signed distance to the design."""
        p = np.asarray(points_xyh, dtype=float).reshape(-1, 3)
        ox, oy = self.design.origin_xy
        local = p - (ox, oy, 0.0)
        within = self.exact_within_m
        x_lo, y_lo, _ = local.min(axis=0)
        x_hi, y_hi, _ = local.max(axis=0)
        f = self._patch_for(float(x_lo) - within, float(x_hi) + within, float(y_lo) - within, float(y_hi) + within).features
        if self.native:
            found = _native.clearances(np.ascontiguousarray(local), f, f.shape[1], len(local), within, INSIDE_EPS)
        else:
            found = _clearances_numpy(local, 1, f, within)
        return _clearance(found[0], ox, oy)

    def _patch_for(self, x_lo: float, x_hi: float, y_lo: float, y_hi: float) -> _Patch:
        """A patch holding the plan box (local coordinates), built when none of those kept does."""
        patches = self._patches
        for i, patch in enumerate(patches):
            if patch.holds(x_lo, x_hi, y_lo, y_hi):
                if i:
                    patches.insert(0, patches.pop(i))
                return patch
        m = PATCH_MARGIN_M
        box = (x_lo - m, x_hi + m, y_lo - m, y_hi + m)
        ox, oy = self.design.origin_xy
        tris = self.design.triangles_near(box[0] + ox, box[1] + ox, box[2] + oy, box[3] + oy)
        new = tris[~self._known[tris]]
        if new.size:
            self._features[new] = _triangle_features(self.design, self._local, new).T
            self._known[new] = True
        patch = _Patch(box, np.ascontiguousarray(self._features[tris].T))
        self.patches_built += 1
        patches.insert(0, patch)
        del patches[PATCHES_KEPT:]
        return patch

    @property
    def native(self) -> bool:
        """Whether the C build of the arithmetic answers (else numpy: the same figures)."""
        return _native is not None and self.use_native


def _clearance(found: tuple, ox: float, oy: float) -> Clearance:
    signed, dv, k, uncovered, x, y, h = found
    if k < 0:
        return Clearance(math.nan, math.nan, -1, (math.nan,) * 3, uncovered)
    return Clearance(signed, dv, k, (x + ox, y + oy, h), uncovered)


def _clearances_numpy(local: np.ndarray, groups: int, f: np.ndarray, within: float) -> list[tuple]:
    """The C build's `clearances` in numpy, the reference it is tested against: for
    `groups` equal groups of local points (M, 3) and a patch's features, per group (signed_m,
    vertical_m, sample, uncovered, x, y, h) of its lowest point (see _native.c).

    For each point: the design's height under it (the largest of the patch's triangles that
    cover it in plan), the signed vertical distance dv, and the Euclidean distance to the
    nearest face, edge or vertex of the triangles whose plan box comes within `within` of it,
    never more than |dv| (the point straight below or above is on the surface): exact where
    the surface is within `within`; beyond that an upper bound of at least `within`."""
    px, py, pz = local[:, 0:1], local[:, 1:2], local[:, 2:3]
    (ax, ay, az, ux, uy, uz, vx, vy, vz, wx, wy, wz, nx, ny, nz,
     m00, m01, m10, m11, dhb, dhc, uu, vv, ww, x_lo, x_hi, y_lo, y_hi) = f
    near = (x_lo <= px + within) & (x_hi >= px - within) & (y_lo <= py + within) & (y_hi >= py - within)
    rx, ry, rz = px - ax, py - ay, pz - az
    l1 = m00 * rx + m01 * ry
    l2 = m10 * rx + m11 * ry
    eps = INSIDE_EPS
    over = near & (l1 >= -eps) & (l2 >= -eps) & (l1 + l2 <= 1.0 + eps)
    heights = np.where(over, az + l1 * dhb + l2 * dhc, -np.inf).max(axis=1, initial=-np.inf)
    covered = heights > -np.inf
    dv = np.where(covered, pz[:, 0] - heights, np.nan)
    # squared distance to each face (where the foot of the perpendicular is inside it: no face
    # is vertical, so the plan weights of the foot decide) and to each edge
    dp = rx * nx + ry * ny + rz * nz
    fx, fy = rx - dp * nx, ry - dp * ny
    k1 = m00 * fx + m01 * fy
    k2 = m10 * fx + m11 * fy
    best = np.where((k1 >= 0.0) & (k2 >= 0.0) & (k1 + k2 <= 1.0), dp * dp, np.inf)
    gg = rx * rx + ry * ry + rz * rz
    sx, sy, sz = rx - ux, ry - uy, rz - uz
    for gx, gy, gz, ex, ey, ez, ee, g2 in ((rx, ry, rz, ux, uy, uz, uu, gg), (rx, ry, rz, vx, vy, vz, vv, gg),
                                          (sx, sy, sz, wx, wy, wz, ww, sx * sx + sy * sy + sz * sz)):
        ge = gx * ex + gy * ey + gz * ez
        t = np.clip(ge / ee, 0.0, 1.0)
        best = np.minimum(best, np.maximum(g2 - t * (2.0 * ge - t * ee), 0.0))  # |g - t e|^2
    dist = np.sqrt(np.where(near, best, np.inf).min(axis=1, initial=np.inf))
    dist = np.minimum(dist, np.abs(dv))
    signed = np.where(dv < 0, -dist, dist)
    out = []
    n = len(local) // groups
    for g in range(groups):
        s, cov = signed[g * n:(g + 1) * n], covered[g * n:(g + 1) * n]
        uncovered = int(n - cov.sum())
        if uncovered == n:
            out.append((math.nan, math.nan, -1, uncovered, math.nan, math.nan, math.nan))
            continue
        k = int(np.nanargmin(s))
        i = g * n + k
        out.append((float(s[k]), float(dv[i]), k, uncovered, float(local[i, 0]), float(local[i, 1]), float(local[i, 2])))
    return out
