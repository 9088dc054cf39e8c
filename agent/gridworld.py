"""Dense voxel-occupancy world: the OctoMap prior map as the planner queries it.

`GridWorld` implements the `agent.world.World` protocol on a boolean occupancy grid (unknown = free):

* `distance(points)` — exact Euclidean distance from each point to the nearest occupied voxel *cube*
  (0 inside one), used by the simulator's strict collision check and the reported `min_obstacle_distance_m`.
  A feature transform (nearest occupied centre of every voxel) gives a lower bound and a search radius;
  points whose bound is under EXACT_RANGE_M get the exact minimum over the occupied cubes in that radius
  (k-d tree over occupied centres). Beyond EXACT_RANGE_M the value is a lower bound (>= EXACT_RANGE_M).
* `clearance(origin, directions, max_range, radius)` — the ray-cast clearance d*(alpha, beta) of AMSwarmX
  (the length of the static-obstacle polar constraint ||p[k] - p_r|| <= d*), by fixed-step marching of all
  rays at once through an "inflated" grid cached per radius (an exact binary dilation, see below).

Clearance error bound (res = voxel size, h = `ray_step`, default res / 4). A voxel is *blocked* for radius r
when the exact distance of its centre to occupied space is < r + res / 2 (for axis-aligned geometry this
blocks exactly the voxels meeting the r-neighbourhood of obstacles, with r rounded up to a voxel face).
A point of a free voxel is then at least r - (sqrt(3) - 1) / 2 * res from occupied space, a point of a
blocked voxel at most r + (1 + sqrt(3)) / 2 * res. Samples sit every h along the ray and the result is the
last free sample before the first blocked one, so with exact clearances d*_exact(r):

    d*_exact(r + RADIUS_EXCESS * res) - h  <=  d*_grid(r)  <=  d*_exact(r - penetration)

    RADIUS_EXCESS = (1 + sqrt(3)) / 2 ~= 1.37,   penetration = (sqrt(3) - 1) / 2 * res + h / 2

i.e. every point of the returned segment is at least r - penetration from occupied space (0.049 m at
res 0.1 m, h 0.025 m — inside the planner's `obstacle_margin` of 0.05 m). Along a ray that meets an
obstacle head-on the result is therefore never longer than the true clearance by more than about
penetration + h; for grazing rays an along-the-ray bound does not exist for any radius error (the tangent
length is ill-conditioned), which is why the bound is stated on the radius.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from agent.world import Box

Array = NDArray[np.float64]
BoolGrid = NDArray[np.bool_]

SQRT3_HALF = math.sqrt(3.0) / 2.0  # circumradius of a unit cube
FACE_HALF = 0.5  # inradius of a unit cube
PENETRATION_VOXELS = SQRT3_HALF - FACE_HALF  # free-voxel point may be this many voxels inside r
RADIUS_EXCESS = SQRT3_HALF + FACE_HALF  # blocked-voxel point is at most r + this many voxels away
DEFAULT_STEP_FRACTION = 0.25  # ray_step = res * this
DEFAULT_NEIGHBOURS = 16  # nearest occupied centres fetched per exact distance query
SEARCH_SLACK_VOXELS = 1e-6  # widen exact-search balls against float rounding
FLOAT_TOL_VOXELS = 1e-9  # geometric comparisons tolerate this much float noise (in voxels)
EXACT_RANGE_M = 0.5  # distances below this are exact; beyond, a lower bound
EXIT_MARGIN_VOXELS = 1e-6  # rays stop this far (in voxels) inside the padded grid's faces
RADIUS_KEY_DECIMALS = 9  # inflated grids are cached per radius rounded to this many decimals


def _point_to_cubes(points: Array, centres: Array, half: float) -> Array:
    """Euclidean distance from points (..., 3) to axis-aligned cubes of half-size `half` at `centres`."""
    q = np.maximum(np.abs(points - centres) - half, 0.0)
    return np.sqrt(np.einsum("...i,...i->...", q, q))


class GridWorld:
    """Static obstacles as a dense occupancy grid (voxel [i, j, k] spans origin + [i, i+1) * res, ...)."""

    def __init__(
        self,
        occupied: ArrayLike,
        origin: ArrayLike,
        resolution: float,
        bounds: tuple[ArrayLike, ArrayLike] | None = None,
        ray_step: float | None = None,
    ) -> None:
        occ = np.asarray(occupied, dtype=bool)
        if occ.ndim != 3 or min(occ.shape) < 1:
            raise ValueError(f"occupancy grid must be a non-empty 3-D boolean array (got shape {occ.shape})")
        res = float(resolution)
        if not (res > 0.0 and math.isfinite(res)):
            raise ValueError(f"resolution must be a positive finite number (got {resolution})")
        org = np.asarray(origin, dtype=np.float64).reshape(-1)
        if org.shape != (3,) or not np.all(np.isfinite(org)):
            raise ValueError(f"origin must be a finite 3-vector (got {origin})")
        self._occ = occ.copy()
        self._occ.setflags(write=False)
        self._res = res
        self._origin = org
        self._origin.setflags(write=False)
        extent_hi = org + res * np.asarray(occ.shape, dtype=np.float64)
        if bounds is None:
            lo, hi = org.copy(), extent_hi
        else:
            lo = np.asarray(bounds[0], dtype=np.float64).reshape(-1)
            hi = np.asarray(bounds[1], dtype=np.float64).reshape(-1)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
                raise ValueError(f"bounds must be two finite 3-vectors (got {bounds})")
            if not np.all(hi > lo):
                raise ValueError(f"bounds need hi > lo on every axis (got {lo.tolist()}, {hi.tolist()})")
        lo.setflags(write=False)
        hi.setflags(write=False)
        self._bounds = (lo, hi)
        step = res * DEFAULT_STEP_FRACTION if ray_step is None else float(ray_step)
        if not 0.0 < step <= res * FACE_HALF:
            raise ValueError(f"ray_step must be in (0, resolution / 2] (got {ray_step})")
        self._step = step
        idx = np.argwhere(self._occ)
        self._occ_centres = org + (idx + 0.5) * res
        self._tree = cKDTree(self._occ_centres) if len(idx) else None
        self._centres_sentinel = np.vstack([self._occ_centres, np.full((1, 3), np.inf)])
        self._float_tol = FLOAT_TOL_VOXELS * res
        self._inflated_cache: dict[float, tuple[BoolGrid, int]] = {}
        self._feature_cache: tuple[NDArray[np.int32], int] | None = None
        self._t_cache = np.zeros(0)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_boxes(
        cls,
        boxes: Sequence[Box],
        lo: ArrayLike,
        hi: ArrayLike,
        resolution: float = 0.1,
        floor: bool = False,
        ray_step: float | None = None,
    ) -> GridWorld:
        """Rasterise axis-aligned boxes on a grid from `lo` (voxel [0,0,0] corner) covering `hi`.

        A voxel is occupied when its cube overlaps a box with positive volume; `floor` also occupies the
        bottom voxel layer (as in the paper's maps, whose floor layer z in [0, res] is occupied). Bounds are
        (lo, hi).
        """
        lo_a = np.asarray(lo, dtype=np.float64)
        hi_a = np.asarray(hi, dtype=np.float64)
        res = float(resolution)
        if not np.all(hi_a > lo_a):
            raise ValueError(f"need hi > lo on every axis (got {lo_a.tolist()}, {hi_a.tolist()})")
        # Tolerate float noise in (hi - lo) / res before rounding up to whole voxels.
        shape = tuple(int(n) for n in np.ceil((hi_a - lo_a) / res - 1e-9))
        occ = np.zeros(shape, dtype=bool)
        cell_lo = [lo_a[a] + res * np.arange(shape[a]) for a in range(3)]
        for box in boxes:
            blo = np.asarray(box.lo, dtype=np.float64)
            bhi = np.asarray(box.hi, dtype=np.float64)
            # 1-D overlaps of positive length; their outer product is the 3-D positive-volume overlap.
            m = [
                np.minimum(cell_lo[a] + res, bhi[a]) - np.maximum(cell_lo[a], blo[a]) > FLOAT_TOL_VOXELS * res
                for a in range(3)
            ]
            occ |= m[0][:, None, None] & m[1][None, :, None] & m[2][None, None, :]
        if floor:
            occ[:, :, 0] = True
        return cls(occ, lo_a, res, bounds=(lo_a, hi_a), ray_step=ray_step)

    # ------------------------------------------------------------------ properties

    @property
    def bounds(self) -> tuple[Array, Array]:
        """Workspace lower and upper corners (3,), (3,)."""
        return self._bounds

    @property
    def resolution(self) -> float:
        return self._res

    @property
    def origin(self) -> Array:
        """World coordinates of the lower corner of voxel [0, 0, 0]."""
        return self._origin

    @property
    def occupied(self) -> BoolGrid:
        """The (read-only) occupancy grid."""
        return self._occ

    @property
    def shape(self) -> tuple[int, int, int]:
        s = self._occ.shape
        return (s[0], s[1], s[2])

    @property
    def ray_step(self) -> float:
        """Sample spacing h along rays in `clearance`."""
        return self._step

    @property
    def penetration_bound(self) -> float:
        """How far inside `radius` a returned clearance segment may reach (module docstring)."""
        return PENETRATION_VOXELS * self._res + 0.5 * self._step

    @property
    def radius_excess_bound(self) -> float:
        """Clearance is at least the exact clearance for radius + this, minus one ray step."""
        return RADIUS_EXCESS * self._res

    # ------------------------------------------------------------------ point queries

    def _indices(self, points: Array) -> NDArray[np.intp]:
        return np.floor((points - self._origin) / self._res).astype(np.intp)

    def occupied_at(self, points: ArrayLike) -> NDArray[np.bool_]:
        """(N,) True where a point lies in an occupied voxel (outside the grid: False)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        idx = self._indices(p)
        inside = np.all((idx >= 0) & (idx < np.asarray(self._occ.shape)), axis=1)
        out = np.zeros(p.shape[0], dtype=bool)
        i = idx[inside]
        out[inside] = self._occ[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def distance(self, points: ArrayLike) -> Array:
        """(N,) Euclidean distance from points (N, 3) to the nearest occupied voxel cube; 0 inside one.

        Exact whenever the distance is below EXACT_RANGE_M; beyond it, a lower bound that is itself
        >= EXACT_RANGE_M (within about sqrt(3) * res of the exact value). inf when nothing is occupied.
        """
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if self._tree is None:
            return np.full(p.shape[0], np.inf)
        out, radius = self._bounds_for_search(p)
        near = np.nonzero(out < EXACT_RANGE_M)[0]
        if len(near):
            out[near] = self._exact(p[near], radius[near])
        return out

    def _features(self) -> tuple[NDArray[np.int32], int]:
        """Flat index of the occupied centre nearest to each voxel of the grid padded by `pad` (lazy)."""
        if self._feature_cache is None:
            pad = int(math.ceil(EXACT_RANGE_M / self._res)) + 2
            occ = np.pad(self._occ, pad, mode="constant", constant_values=False)
            idx = ndimage.distance_transform_edt(~occ, return_distances=False, return_indices=True)
            feat = np.ravel_multi_index(tuple(idx), occ.shape).astype(np.int32)
            feat.setflags(write=False)
            self._feature_cache = (feat, pad)
        return self._feature_cache

    def _bounds_for_search(self, p: Array) -> tuple[Array, Array]:
        """Lower bound on D(p) and the radius around p holding the centre of every cube that can be nearest.

        With v the voxel of p (clipped to the padded grid), c_v its centre and f the occupied centre nearest
        to c_v (at e = |c_v - f|): every occupied centre is >= e - |p - c_v| from p, a cube is no nearer than
        its centre minus sqrt(3)/2 res, and D(p) <= dist(p, cube f) =: U, so candidates lie within
        U + sqrt(3)/2 res.
        Points outside the padded grid are >= EXACT_RANGE_M from the grid box, which bounds them below too.
        """
        feat, pad = self._features()
        res = self._res
        shape = np.asarray(feat.shape)
        v = np.clip(np.floor((p - self._origin) / res).astype(np.intp) + pad, 0, shape - 1)
        f = np.stack(np.unravel_index(feat[v[:, 0], v[:, 1], v[:, 2]], feat.shape), axis=1)
        c_v = self._origin + (v - pad + 0.5) * res
        c_f = self._origin + (f - pad + 0.5) * res
        e = np.linalg.norm(c_v - c_f, axis=1)
        lower = e - np.linalg.norm(p - c_v, axis=1) - SQRT3_HALF * res
        grid_hi = self._origin + res * np.asarray(self._occ.shape)
        box = np.linalg.norm(np.maximum(np.maximum(self._origin - p, p - grid_hi), 0.0), axis=1)
        upper = _point_to_cubes(p, c_f, FACE_HALF * res)
        radius = upper + (SQRT3_HALF + SEARCH_SLACK_VOXELS) * res
        return np.maximum(np.maximum(lower, box), 0.0), radius

    def _exact(self, p: Array, search_radius: Array) -> Array:
        """Exact point-to-cubes distance: minimum over occupied cubes with centres within `search_radius`.

        The k nearest centres (one array call) settle every point whose k-th neighbour lies beyond its radius;
        the rest (points with many equidistant candidates, e.g. far above a floor) get a ball search.
        """
        assert self._tree is not None
        half = FACE_HALF * self._res
        k = min(DEFAULT_NEIGHBOURS, len(self._occ_centres))
        dist, idx = self._tree.query(p, k=k, distance_upper_bound=float(search_radius.max()))
        dist = dist.reshape(len(p), k)
        idx = idx.reshape(len(p), k)  # missing neighbours have index len(centres): the inf sentinel row
        d = _point_to_cubes(p[:, None, :], self._centres_sentinel[idx], half).min(axis=1)
        for i in np.nonzero(dist[:, -1] <= search_radius)[0]:
            ball = self._tree.query_ball_point(p[i], search_radius[i])
            d[i] = _point_to_cubes(p[i], self._occ_centres[ball], half).min()
        return d

    # ------------------------------------------------------------------ ray casting (d*)

    def _inflated_padded(self, radius: float) -> tuple[BoolGrid, int]:
        """Blocked-voxel grid for `radius`, padded by `pad` free-or-inflated voxels on every side."""
        key = round(float(radius), RADIUS_KEY_DECIMALS)
        hit = self._inflated_cache.get(key)
        if hit is not None:
            return hit
        if key < 0.0 or not math.isfinite(key):
            raise ValueError(f"radius must be a finite number >= 0 (got {radius})")
        res = self._res
        threshold = key + FACE_HALF * res  # blocked: centre distance to occupied space < r + res/2
        # Exact: voxel v is blocked iff some occupied u has res * ||max(|u - v| - 1/2, 0)|| (the distance from
        # the centre of v to the cube of u) below the threshold, i.e. a binary dilation by that offset set.
        reach = int(math.ceil(threshold / res + FACE_HALF))
        span = np.arange(-reach, reach + 1)
        offsets = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1)
        centre_to_cube = res * np.linalg.norm(np.maximum(np.abs(offsets) - FACE_HALF, 0.0), axis=-1)
        structure = centre_to_cube < threshold - self._float_tol
        pad = reach + 1  # the outermost padded layer is always free
        occ = np.pad(self._occ, pad, mode="constant", constant_values=False)
        blocked = ndimage.binary_dilation(occ, structure=structure) if self._tree is not None else occ
        blocked.setflags(write=False)
        self._inflated_cache[key] = (blocked, pad)
        return blocked, pad

    def inflated(self, radius: float) -> BoolGrid:
        """(nx, ny, nz) read-only grid of voxels blocked for a sphere of `radius` (guidance / path search)."""
        blocked, pad = self._inflated_padded(radius)
        nx, ny, nz = self.shape
        return blocked[pad : pad + nx, pad : pad + ny, pad : pad + nz]

    def clearance(
        self, origin: ArrayLike, directions: ArrayLike, max_range: ArrayLike | float, radius: float
    ) -> Array:
        """Ray-cast clearance d* (N,) along unit directions (N, 3) from one origin (3,) or origins (N, 3).

        The last sample (every `ray_step`, the final one exactly at max_range) before the first sample in a
        voxel blocked for `radius`; 0 when the origin's voxel is blocked. Error bound: module docstring.
        """
        dirs = np.atleast_2d(np.asarray(directions, dtype=np.float64))
        n = dirs.shape[0]
        if np.ndim(max_range) == 0:
            rng = np.full(n, max(float(max_range), 0.0))  # type: ignore[arg-type]
        else:
            rng = np.maximum(np.asarray(max_range, dtype=np.float64).reshape(n), 0.0)
        if n == 0:
            return rng
        blocked, pad = self._inflated_padded(radius)
        shape = blocked.shape
        # Continuous voxel coordinates in the padded grid: origins (1, 3) or (N, 3), directions (N, 3).
        o_vox = (np.asarray(origin, dtype=np.float64).reshape(-1, 3) - self._origin) * (1.0 / self._res) + pad
        d_vox = dirs * (1.0 / self._res)
        # Beyond the padded grid every point is farther than the inflation from occupied voxels (free), so
        # march each ray only until it leaves the grid (slab exit, kept a little inside the last voxel).
        far_face = np.asarray(shape, dtype=np.float64) - EXIT_MARGIN_VOXELS
        inside = np.broadcast_to(((o_vox >= 0.0) & (o_vox < far_face)).all(axis=1), (n,))
        with np.errstate(divide="ignore", invalid="ignore"):
            exit_t = np.where(d_vox > 0.0, far_face - o_vox, EXIT_MARGIN_VOXELS - o_vox) / d_vox
        exit_t[d_vox == 0.0] = np.inf
        limit = np.minimum(rng, np.maximum(exit_t.min(axis=1), 0.0))
        if not inside.all():  # park the outside origins on a valid voxel; they are redone below
            limit *= inside
            o_vox = np.where(inside[:, None], o_vox, 0.0)
        h = self._step
        n_steps = int(limit.max() / h) + 2  # samples 0, h, 2h, ... and the last one clipped onto the limit
        t = np.minimum(self._sample_t(n_steps), limit[:, None])  # (N, S)
        # Flat index of each sample's voxel, one axis at a time (cheaper than an (N, S, 3) array).
        flat = (t * d_vox[:, 0:1] + o_vox[:, 0:1]).astype(np.intp)
        flat *= shape[1] * shape[2]
        flat += (t * d_vox[:, 1:2] + o_vox[:, 1:2]).astype(np.intp) * shape[2]
        flat += (t * d_vox[:, 2:3] + o_vox[:, 2:3]).astype(np.intp)
        hit = blocked.ravel()[flat]  # (N, S)
        rows = np.arange(n)
        first = hit.argmax(axis=1)
        result = np.where(hit[rows, first], t[rows, np.maximum(first - 1, 0)], rng)
        if not inside.all():  # rare: origins outside the padded grid take the general (clipped) path
            out = np.nonzero(~inside)[0]
            o_out = (np.asarray(origin, dtype=np.float64).reshape(-1, 3) - self._origin) / self._res + pad
            o_out = np.broadcast_to(o_out, (n, 3))[out]
            result[out] = self._clearance_clipped(o_out, d_vox[out], rng[out], blocked)
        return result

    def _sample_t(self, n_steps: int) -> Array:
        """Sample parameters 0, h, 2h, ... (cached, grown on demand)."""
        if len(self._t_cache) < n_steps:
            self._t_cache = np.arange(max(n_steps, 2 * len(self._t_cache))) * self._step
        return self._t_cache[:n_steps]

    def _clearance_clipped(self, o_vox: Array, d_vox: Array, rng: Array, blocked: BoolGrid) -> Array:
        """`clearance` for origins outside the padded grid: sample the whole range, clip onto the free rim."""
        h = self._step
        n = len(rng)
        n_steps = int(math.ceil(float(rng.max()) / h)) + 1
        t = np.minimum(np.arange(n_steps) * h, rng[:, None])
        coords = o_vox[:, None, :] + t[:, :, None] * d_vox[:, None, :]
        ijk = np.clip(coords, 0, np.asarray(blocked.shape) - 1).astype(np.intp)
        hit = blocked[ijk[..., 0], ijk[..., 1], ijk[..., 2]]
        rows = np.arange(n)
        first = hit.argmax(axis=1)
        any_hit = hit[rows, first]
        last_free = t[rows, np.maximum(first - 1, 0)]
        return np.where(any_hit, np.where(first > 0, last_free, 0.0), rng)
