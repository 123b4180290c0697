"""A procedural 3D world: the camera view at any robot pose, deterministic from a seed.

The synthetic recordings (``gemnav-data synth``) render it along scripted motions, and a
closed-loop evaluation can render it wherever a policy drives. The scene is a ground plane
(tiled, position-dependent colours and a 1 m grid), a sky gradient with a distant skyline that
depends on the absolute heading, and a field of coloured, textured vertical landmarks
(cylinders and oriented boxes) scattered in a disc around the origin.

Frames and camera (docs/DESIGN.md conventions): world x/y is the ground plane, z up. The camera
sits at the robot pose ``(x_m, y_m)``, ``camera_height_m`` above the ground, looking along body
+x; ``yaw_rad`` is counter-clockwise from world +x. It is a level pinhole with square pixels
and a lens shift that puts the horizon at ``horizon_frac`` of the image height (verticals stay
vertical). Image columns run to the robot's right (body -y), rows downwards.

Rendering is vectorised numpy: the sky and ground are computed per pixel from per-row and
per-column rays (inverse perspective for the ground), landmarks by casting one 2D ray per
pixel column against every landmark in view and painting the nearest ``layers`` hits per column
far to near (a tall landmark shows above a nearer short one). A landmark whose footprint
contains the camera is not drawn (its surfaces face away); :meth:`World.clearance_m` lets a
motion planner keep the camera out of them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from gemnav_data.errors import GemNavDataError

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]
Style = Literal["campus", "yard"]

# Landmark kinds and texture patterns (codes stored per landmark).
CYLINDER, BOX = 0, 1
SOLID, BANDS, STRIPES, CHECKER, CAP = 0, 1, 2, 3, 4
_NEAR_M = 0.05  # hits closer than this along the optical axis are clipped

# BGR palettes, 0..1. "campus" is sunny paving and lawn (SCAND-like); "yard" is an overcast
# asphalt yard (TokenWalker-like): the two corpora then differ in appearance as the real ones do.
_PALETTES: dict[str, dict[str, tuple[float, float, float]]] = {
    "campus": {
        "zenith": (0.86, 0.55, 0.30), "haze": (0.92, 0.86, 0.80), "hills": (0.62, 0.60, 0.52),
        "ground_a": (0.45, 0.50, 0.52), "ground_b": (0.25, 0.52, 0.34), "line": (0.20, 0.20, 0.22),
    },
    "yard": {
        "zenith": (0.70, 0.68, 0.66), "haze": (0.82, 0.82, 0.80), "hills": (0.48, 0.52, 0.50),
        "ground_a": (0.36, 0.36, 0.37), "ground_b": (0.30, 0.38, 0.40), "line": (0.75, 0.85, 0.88),
    },
}


@dataclass(frozen=True)
class WorldConfig:
    """Scene and camera settings; every field is validated at once by :meth:`validate`."""

    # Landmarks are scattered uniformly in a disc of this radius around the origin (m).
    field_radius_m: float = 40.0
    n_cylinders: int = 110
    n_boxes: int = 60
    # Free ground kept between any two landmark footprints (m), so a robot can pass between.
    min_gap_m: float = 1.5
    camera_height_m: float = 0.8
    # Horizon row as a fraction of the image height (< 0.5 shows more ground than sky).
    horizon_frac: float = 0.45
    # Landmarks beyond this range are culled; the fog hides the cut (m).
    view_distance_m: float = 70.0
    # Distance at which fog reaches 63% of the haze colour (m).
    fog_distance_m: float = 30.0
    # Landmark hits painted per pixel column (nearest first; more = fewer occlusion errors).
    layers: int = 3
    style: Style = "campus"

    def validate(self) -> None:
        problems = []
        for name in ("field_radius_m", "camera_height_m", "view_distance_m", "fog_distance_m"):
            if not float(getattr(self, name)) > 0.0:
                problems.append(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("n_cylinders", "n_boxes"):
            if int(getattr(self, name)) < 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.min_gap_m < 0.0:
            problems.append(f"min_gap_m must be >= 0, got {self.min_gap_m!r}")
        if not 0.05 <= self.horizon_frac <= 0.95:
            problems.append(f"horizon_frac must be in [0.05, 0.95], got {self.horizon_frac!r}")
        if self.layers < 1:
            problems.append(f"layers must be >= 1, got {self.layers!r}")
        if self.style not in _PALETTES:
            problems.append(f"style must be one of {sorted(_PALETTES)}, got {self.style!r}")
        if problems:
            raise GemNavDataError("WorldConfig: " + "; ".join(problems))


def _hsv_to_bgr(h: F64, s: F64, v: F64) -> F64:
    """Vectorised HSV (all in [0, 1]) to BGR in [0, 1], shape (n, 3)."""
    i = np.floor(h * 6.0).astype(np.int64) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    r = np.choose(i, [v, q, p, p, t, v])
    g = np.choose(i, [t, v, v, q, p, p])
    b = np.choose(i, [p, p, t, v, v, q])
    return np.stack([b, g, r], axis=-1)


def _hash01(ix: NDArray[np.int64], iy: NDArray[np.int64], salt: int) -> F32:
    """A deterministic pseudo-random value in [0, 1) per integer cell (no RNG state)."""
    h = (ix * np.int64(73856093)) ^ (iy * np.int64(19349663)) ^ np.int64(salt)
    h = (h ^ (h >> np.int64(13))) * np.int64(1274126177)
    h = h ^ (h >> np.int64(16))
    return ((h & np.int64(0xFFFF)).astype(np.float32)) / np.float32(65536.0)


class World:
    """A seeded world; ``render`` gives the camera image at any pose.

    ``World(seed)`` always builds the same landmarks; ``render`` is a pure function of the pose
    and image size, so the same inputs give byte-identical images.
    """

    def __init__(self, seed: int, config: WorldConfig | None = None) -> None:
        self.seed = int(seed)
        self.config = config or WorldConfig()
        self.config.validate()
        rng = np.random.default_rng(self.seed)
        palette = _PALETTES[self.config.style]
        self._palette = {k: np.asarray(v, np.float32) for k, v in palette.items()}
        self._place_landmarks(rng)
        # Skyline: elevation (tan) as a 2pi-periodic function of world azimuth.
        k = np.arange(1, 7)
        self._sky_k = k.astype(np.float64)
        self._sky_amp = rng.uniform(0.004, 0.025, k.size) / k**0.5
        self._sky_phase = rng.uniform(0.0, 2.0 * np.pi, k.size)
        self._ground_salt = int(rng.integers(1, 2**31 - 1))
        sun = rng.uniform(0.0, 2.0 * np.pi)
        self._sun = np.array([np.cos(sun), np.sin(sun)])

    def to_dict(self) -> dict[str, object]:
        """Seed and config: ``World(d["seed"], WorldConfig(**d["config"]))`` rebuilds it."""
        return {"seed": self.seed, "config": asdict(self.config)}

    # ------------------------------------------------------------------ scene construction
    def _place_landmarks(self, rng: np.random.Generator) -> None:
        cfg = self.config
        n = cfg.n_cylinders + cfg.n_boxes
        kind = np.array([CYLINDER] * cfg.n_cylinders + [BOX] * cfg.n_boxes, np.int64)
        rng.shuffle(kind)
        radius = rng.uniform(0.15, 0.6, n)  # cylinders
        half = rng.uniform(0.3, 1.4, (n, 2))  # boxes, half sizes along their own x, y
        bound = np.where(kind == CYLINDER, radius, np.hypot(half[:, 0], half[:, 1]))
        height = np.where(kind == CYLINDER, rng.uniform(1.0, 4.5, n), rng.uniform(0.6, 3.0, n))
        # Greedy dart throwing over oversampled candidates: construction runs once per world.
        m = 8 * max(n, 1)
        r = cfg.field_radius_m * np.sqrt(rng.uniform(0.0, 1.0, m))
        a = rng.uniform(0.0, 2.0 * np.pi, m)
        cand = np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)
        xy = np.zeros((n, 2))
        placed = 0
        for c in cand:
            if placed == n:
                break
            if placed:
                d = np.hypot(*(xy[:placed] - c).T) - bound[:placed] - bound[placed]
                if d.min() < cfg.min_gap_m:
                    continue
            xy[placed] = c
            placed += 1
        if placed < n:
            raise GemNavDataError(
                f"WorldConfig: only {placed} of {n} landmarks fit in field_radius_m="
                f"{cfg.field_radius_m} with min_gap_m={cfg.min_gap_m}; enlarge the field or "
                "use fewer landmarks"
            )
        hue = rng.uniform(0.0, 1.0, n)
        col = _hsv_to_bgr(hue, rng.uniform(0.45, 1.0, n), rng.uniform(0.45, 1.0, n))
        col2 = _hsv_to_bgr((hue + rng.uniform(0.25, 0.75, n)) % 1.0, rng.uniform(0.2, 0.9, n),
                           rng.uniform(0.2, 1.0, n))
        self.kind, self.xy_m, self.height_m, self.bound_m = kind, xy, height, bound
        self.radius_m = radius
        self.half_m = half
        self.rot_rad = rng.uniform(0.0, np.pi, n)
        self.color = col.astype(np.float32)
        self.color2 = col2.astype(np.float32)
        self.pattern = rng.integers(0, 5, n)
        self.pattern_m = rng.uniform(0.2, 0.7, n)

    # ------------------------------------------------------------------ geometry queries
    def clearance_m(self, xy_m: NDArray[np.floating]) -> F64:
        """Distance (m) from points (..., 2) to the nearest landmark surface (< 0 inside one)."""
        p = np.asarray(xy_m, np.float64)[..., None, :] - self.xy_m  # (..., n, 2)
        cyl = np.hypot(p[..., 0], p[..., 1]) - self.radius_m
        c, s = np.cos(self.rot_rad), np.sin(self.rot_rad)
        qx = np.abs(c * p[..., 0] + s * p[..., 1]) - self.half_m[:, 0]
        qy = np.abs(-s * p[..., 0] + c * p[..., 1]) - self.half_m[:, 1]
        box = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
        d = np.where(self.kind == CYLINDER, cyl, box)
        if d.shape[-1] == 0:
            return np.full(d.shape[:-1], np.inf)
        return np.asarray(d.min(axis=-1), np.float64)

    # ------------------------------------------------------------------ rendering
    def render(self, x_m: float, y_m: float, yaw_rad: float, width: int, height: int,
               hfov_deg: float = 90.0) -> NDArray[np.uint8]:
        """The camera image (height, width, 3) uint8 BGR at robot pose (x_m, y_m, yaw_rad).

        ``hfov_deg`` is the horizontal field of view; pixels are square, so the vertical field
        follows from the aspect ratio. Any pose is allowed, inside or outside the landmark field.
        """
        if width < 1 or height < 1 or not 1.0 <= hfov_deg <= 170.0:
            raise GemNavDataError(
                f"World.render: need width, height >= 1 and 1 <= hfov_deg <= 170, got "
                f"{width}x{height}, hfov_deg={hfov_deg}; pass a positive image size"
            )
        cfg = self.config
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2.0)
        cy = cfg.horizon_frac * height
        col_tan = (np.arange(width) + 0.5 - 0.5 * width) / f  # > 0 right of centre
        row_off = np.arange(height) + 0.5 - cy  # > 0 below the horizon
        cos_y, sin_y = np.cos(yaw_rad), np.sin(yaw_rad)
        # Unnormalised column rays: forward + right * tan, so the ray parameter is the depth.
        dx = cos_y + col_tan * sin_y
        dy = sin_y - col_tan * cos_y
        img = np.empty((height, width, 3), np.float32)
        n_sky = int(np.count_nonzero(row_off <= 0.0))  # sky rows are the top ones
        self._paint_sky(img[:n_sky], -row_off[:n_sky] / f, yaw_rad - np.arctan(col_tan))
        self._paint_ground(img[n_sky:], row_off[n_sky:] / f, x_m, y_m, dx, dy, f)
        self._paint_landmarks(img, x_m, y_m, dx, dy, f, cy, cos_y, sin_y,
                              col_tan.max(initial=0.0))
        return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)

    def _paint_sky(self, out: F32, el_tan: F64, az: F64) -> None:
        pal = self._palette
        t = np.clip(el_tan / 0.8, 0.0, 1.0) ** 0.6
        rows = pal["haze"] + (pal["zenith"] - pal["haze"]) * t[:, None].astype(np.float32)
        out[:] = rows[:, None, :]
        hill = 0.012 + np.sin(az[:, None] * self._sky_k + self._sky_phase) @ self._sky_amp
        mask = el_tan[:, None] < hill[None, :]
        out[mask] = 0.55 * pal["hills"] + 0.45 * pal["haze"]

    def _paint_ground(self, out: F32, q: F64, x_m: float, y_m: float, dx: F64, dy: F64,
                      f: float) -> None:
        if out.shape[0] == 0:
            return
        pal, hc = self._palette, self.config.camera_height_m
        depth = (hc / q).astype(np.float32)[:, None]  # (rows, 1)
        gx = np.float32(x_m) + depth * dx.astype(np.float32)
        gy = np.float32(y_m) + depth * dy.astype(np.float32)
        # Two materials on 6 m cells, brightness varying on 2 m tiles: the floor itself tells
        # places apart, as paving and lawn do.
        mat = _hash01(np.floor(gx / 6.0).astype(np.int64), np.floor(gy / 6.0).astype(np.int64),
                      self._ground_salt) < 0.35
        tile = _hash01(np.floor(gx / 2.0).astype(np.int64), np.floor(gy / 2.0).astype(np.int64),
                       self._ground_salt + 1)
        base = np.where(mat[..., None], pal["ground_b"], pal["ground_a"])
        col = base * (0.8 + 0.4 * tile)[..., None]
        # 1 m grid lines, box-filtered by the pixel footprint so distant lines fade, not alias.
        foot = np.maximum(depth / f, depth * depth / (f * hc)).astype(np.float32)
        w = np.float32(0.05)
        dist = np.minimum(np.abs(gx - np.round(gx)), np.abs(gy - np.round(gy)))
        cover = np.clip(1.0 - dist / np.maximum(w, foot), 0.0, 1.0) * np.minimum(1.0, w / foot)
        cover = cover[..., None]
        col = col * (1.0 - cover) + pal["line"] * cover
        fog = (1.0 - np.exp(-depth / self.config.fog_distance_m))[..., None]
        out[:] = col * (1.0 - fog) + pal["haze"] * fog

    def _paint_landmarks(self, img: F32, x_m: float, y_m: float, dx: F64, dy: F64, f: float,
                         cy: float, cos_y: float, sin_y: float, tan_half: float) -> None:
        cfg = self.config
        rel = self.xy_m - np.array([x_m, y_m])
        fwd = rel[:, 0] * cos_y + rel[:, 1] * sin_y
        lat = np.abs(-rel[:, 0] * sin_y + rel[:, 1] * cos_y)
        b = self.bound_m
        keep = ((fwd + b > _NEAR_M) & (fwd - b < cfg.view_distance_m)
                & (lat - b < (fwd + b) * tan_half + b))
        idx = np.nonzero(keep)[0]
        if idx.size == 0:
            return
        depth, utex, nx, ny = self._cast(idx, x_m, y_m, dx, dy)  # each (W, k)
        k = min(cfg.layers, idx.size)
        if idx.size > k:
            near = np.argpartition(depth, k - 1, axis=1)[:, :k]
        else:
            near = np.broadcast_to(np.arange(k), depth.shape).copy()
        order = np.argsort(np.take_along_axis(depth, near, axis=1), axis=1)
        near = np.take_along_axis(near, order, axis=1)
        shade_all = 0.65 + 0.35 * np.maximum(0.0, nx * self._sun[0] + ny * self._sun[1])
        hc, height = cfg.camera_height_m, img.shape[0]
        cols = np.arange(depth.shape[0])
        for layer in range(k - 1, -1, -1):
            j = near[:, layer]
            d = depth[cols, j]
            ok = np.isfinite(d)
            if not ok.any():
                continue
            c_idx = cols[ok]
            d, j = d[ok], j[ok]
            lm = idx[j]
            top = cy - f * (self.height_m[lm] - hc) / d
            bot = cy + f * hc / d
            r0 = np.clip(np.ceil(top - 0.5), 0, height).astype(np.int64)
            r1 = np.clip(np.ceil(bot - 0.5), 0, height).astype(np.int64)
            n_rows = r1 - r0
            if n_rows.sum() == 0:
                continue
            # One entry per covered pixel, without a Python loop: repeat columns by run length.
            pc = np.repeat(np.arange(c_idx.size), n_rows)
            starts = np.cumsum(n_rows) - n_rows
            pr = r0[pc] + (np.arange(pc.size) - starts[pc])
            pd = d[pc]
            z = hc - (pr + 0.5 - cy) * pd / f
            u = utex[c_idx, j][pc]
            plm = lm[pc]
            s = self.pattern_m[plm]
            pat = self.pattern[plm]
            bands = np.floor(z / s) % 2 == 1
            stripes = np.floor(u / s) % 2 == 1
            alt = np.select(
                [pat == BANDS, pat == STRIPES, pat == CHECKER, pat == CAP],
                [bands, stripes, bands ^ stripes, z > 0.8 * self.height_m[plm]],
                default=False,
            )
            col = np.where(alt[:, None], self.color2[plm], self.color[plm])
            col = col * shade_all[c_idx, j][pc, None].astype(np.float32)
            fog = (1.0 - np.exp(-pd / cfg.fog_distance_m)).astype(np.float32)[:, None]
            img[pr, c_idx[pc]] = col * (1.0 - fog) + self._palette["haze"] * fog

    def _cast(self, idx: NDArray[np.int64], x_m: float, y_m: float, dx: F64,
              dy: F64) -> tuple[F64, F64, F64, F64]:
        """Depth, texture coordinate (m along the surface) and world normal of each column ray's
        entry into each landmark in ``idx`` (columns x landmarks); depth inf where it misses."""
        cyl = self.kind[idx] == CYLINDER
        parts = [self._cast_cylinders(idx[cyl], x_m, y_m, dx, dy),
                 self._cast_boxes(idx[~cyl], x_m, y_m, dx, dy)]
        order = np.argsort(np.concatenate([np.nonzero(cyl)[0], np.nonzero(~cyl)[0]]))
        c, b = parts
        depth, utex, nx, ny = (np.concatenate([c[k], b[k]], axis=1)[:, order] for k in range(4))
        hit = np.isfinite(depth)
        return depth, np.where(hit, utex, 0.0), np.where(hit, nx, 0.0), np.where(hit, ny, 0.0)

    def _cast_cylinders(self, idx: NDArray[np.int64], x_m: float, y_m: float, dx: F64,
                        dy: F64) -> tuple[F64, F64, F64, F64]:
        ox = x_m - self.xy_m[idx, 0]  # camera relative to the axis
        oy = y_m - self.xy_m[idx, 1]
        dxc, dyc = dx[:, None], dy[:, None]
        r = self.radius_m[idx]
        # |o + t d|^2 = r^2, entry root.
        a2 = (dx * dx + dy * dy)[:, None]
        bq = dxc * ox + dyc * oy
        disc = bq * bq - a2 * (ox * ox + oy * oy - r * r)
        t = (-bq - np.sqrt(np.maximum(disc, 0.0))) / a2
        t = np.where((disc > 0.0) & (t > _NEAR_M), t, np.inf)
        with np.errstate(invalid="ignore"):
            hx, hy = ox + t * dxc, oy + t * dyc
            return t, np.arctan2(hy, hx) * r, hx / r, hy / r

    def _cast_boxes(self, idx: NDArray[np.int64], x_m: float, y_m: float, dx: F64,
                    dy: F64) -> tuple[F64, F64, F64, F64]:
        ox = x_m - self.xy_m[idx, 0]  # camera relative to the centre
        oy = y_m - self.xy_m[idx, 1]
        dxc, dyc = dx[:, None], dy[:, None]
        # Slab test in the box frame.
        c, s = np.cos(self.rot_rad[idx]), np.sin(self.rot_rad[idx])
        hxb, hyb = self.half_m[idx, 0], self.half_m[idx, 1]
        lox, loy = c * ox + s * oy, -s * ox + c * oy
        ldx, ldy = c * dxc + s * dyc, -s * dxc + c * dyc
        ldx = np.where(np.abs(ldx) < 1e-12, 1e-12, ldx)
        ldy = np.where(np.abs(ldy) < 1e-12, 1e-12, ldy)
        tx1, tx2 = (-hxb - lox) / ldx, (hxb - lox) / ldx
        ty1, ty2 = (-hyb - loy) / ldy, (hyb - loy) / ldy
        txn, tyn = np.minimum(tx1, tx2), np.minimum(ty1, ty2)
        t_near = np.maximum(txn, tyn)
        t_far = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
        t = np.where((t_near <= t_far) & (t_near > _NEAR_M), t_near, np.inf)
        x_face = txn > tyn
        lnx = np.where(x_face, -np.sign(ldx), 0.0)
        lny = np.where(x_face, 0.0, -np.sign(ldy))
        with np.errstate(invalid="ignore"):
            u = np.where(x_face, loy + t * ldy + hyb, lox + t * ldx + hxb)
        return t, u, c * lnx - s * lny, s * lnx + c * lny
