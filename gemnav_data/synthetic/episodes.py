"""Closed-loop episodes: seeded start/goal pairs in one procedural world, one Parquet file.

``make_episodes(EpisodeConfig(seed=S, n=N))`` draws, per episode, a start pose and a goal pose
the way the training goals are drawn: the straight-line distance d ~ U[d_min, d_max) (2-14 m,
the distance sampler's range above the stop radius), the goal's yaw the heading the robot
arrives with (the last leg of the shortest path), as a recorded goal frame's yaw is the heading
the robot drove with. Both poses keep ``min_clearance_m`` from every landmark and lie inside the
arena, and the goal is reachable (a planned path exists; its length is the SPL reference). A
share (``out_of_view_frac``, exactly ``round(frac * n)`` episodes, dealt by a seeded
permutation) of the episodes starts with the goal bearing outside the camera's
horizontal field of view, so the robot must turn to find it; the rest start with it inside.
Modalities 4 / 5 / 6 are dealt in equal shares (a seeded permutation). The goal image is
rendered at the goal pose with the episode camera and stored as JPEG bytes (the encoding the
synthetic corpus uses).

The file records (Parquet key ``gemnav_sim``) the world version, the seed, the world seed and
the world's fingerprint, and the camera. :func:`read_episodes` refuses a file from another
world version, and one whose seed no longer rebuilds the recorded world (the goal images are
re-rendered and compared too), naming both values: numbers on such a file would not compare.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import write_atomic
from gemnav_data.geometry import wrap_angle
from gemnav_data.manifest import MODALITY_EGO, MODALITY_EGO_POSE, MODALITY_POSE
from gemnav_data.synthetic.planner import PlannerConfig, path_length_m, plan_path
from gemnav_data.synthetic.synth import JPEG_QUALITY, PROFILES
from gemnav_data.synthetic.world import World, WorldConfig

# Bump when World's placement or rendering changes: episode files of an older world are refused.
WORLD_VERSION = 1
EPISODES_VERSION = 1
META_KEY = b"gemnav_sim"
_MODALITIES = (MODALITY_POSE, MODALITY_EGO_POSE, MODALITY_EGO)


@dataclass(frozen=True)
class EpisodeConfig:
    """One episode set; :meth:`validate` reports every problem at once."""

    seed: int = 0
    n: int = 30
    d_min_m: float = 2.0
    d_max_m: float = 14.0
    out_of_view_frac: float = 0.3
    # The camera and look of a synthetic corpus profile (scand-spot: 90 deg, 0.7 m, campus).
    profile: str = "scand-spot"
    # The embedded default corpus's image size (``gemnav-data synth`` default).
    width: int = 96
    height: int = 54
    min_clearance_m: float = 0.7
    # Start and goal stay inside this fraction of the landmark field's radius (synth: 0.6).
    arena_frac: float = 0.6

    def validate(self) -> None:
        problems = []
        if self.n < 1:
            problems.append(f"--n must be >= 1, got {self.n}")
        if self.seed < 0:
            problems.append(f"--seed must be >= 0, got {self.seed}")
        if not 0.0 < self.d_min_m < self.d_max_m <= 15.0:
            problems.append(f"need 0 < d_min_m < d_max_m <= 15 (the value bins' range), got "
                            f"{self.d_min_m}, {self.d_max_m}")
        if not 0.0 <= self.out_of_view_frac <= 1.0:
            problems.append(f"out_of_view_frac must be in [0, 1], got {self.out_of_view_frac}")
        if self.profile not in PROFILES:
            problems.append(f"--profile {self.profile!r} unknown; choose one of "
                            f"{', '.join(PROFILES)}")
        if self.width < 16 or self.height < 16:
            problems.append(f"--width/--height must be >= 16, got {self.width}x{self.height}")
        if problems:
            raise GemNavDataError("episodes: " + "; ".join(problems))

    @property
    def hfov_deg(self) -> float:
        return PROFILES[self.profile].hfov_deg


def world_seed(seed: int) -> int:
    """The world of episode seed ``seed`` (distinct from every synth recording's world)."""
    state = np.random.SeedSequence([seed, zlib.crc32(b"gemnav-sim")]).generate_state(1)
    return int(state[0])


def build_world(seed: int, profile: str) -> World:
    prof = PROFILES[profile]
    return World(world_seed(seed), WorldConfig(camera_height_m=prof.camera_height_m,
                                               style=prof.style))


def world_fingerprint(world: World) -> str:
    """sha256 over the config and every landmark array: two worlds with one fingerprint match."""
    h = hashlib.sha256(json.dumps(world.to_dict(), sort_keys=True).encode())
    for arr in (world.kind, world.xy_m, world.height_m, world.radius_m, world.half_m,
                world.rot_rad, world.color, world.color2, world.pattern, world.pattern_m):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def encode_jpeg(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise GemNavDataError(f"episodes: JPEG encoding failed for a {img.shape} image")
    return bytes(buf.tobytes())


def _free_point(rng: np.random.Generator, world: World, radius: float, clear: float) -> np.ndarray:
    for _ in range(500):
        r, a = radius * np.sqrt(rng.uniform()), rng.uniform(-np.pi, np.pi)
        p = np.array([r * np.cos(a), r * np.sin(a)])
        if world.clearance_m(p[None])[0] >= clear:
            return p
    raise GemNavDataError("episodes: no free start point found; the world is too dense")


def _one_episode(world: World, cfg: EpisodeConfig, index: int,
                 out_of_view: bool) -> dict[str, Any]:
    rng = np.random.default_rng([cfg.seed, index])
    arena = cfg.arena_frac * world.config.field_radius_m
    planner = PlannerConfig()
    for _ in range(200):
        start = _free_point(rng, world, arena, cfg.min_clearance_m)
        d = float(rng.uniform(cfg.d_min_m, cfg.d_max_m))
        a = float(rng.uniform(-np.pi, np.pi))
        goal = start + d * np.array([np.cos(a), np.sin(a)])
        if np.hypot(*goal) > arena or world.clearance_m(goal[None])[0] < cfg.min_clearance_m:
            continue
        path = plan_path(start, goal, world.clearance_m, planner)
        # Reachable without a long detour (a goal behind a wall of landmarks is not the task).
        if path is None or path_length_m(path) > 1.5 * d + 2.0:
            continue
        break
    else:
        raise GemNavDataError(f"episodes: episode {index}: no reachable goal in 200 draws")
    last = path[-1] - path[-2]
    goal_yaw = float(np.arctan2(last[1], last[0]))
    half = np.radians(cfg.hfov_deg) / 2.0
    # Bearing of the goal in the start's body frame: inside the view (5 deg in from its edge)
    # or outside it (5 deg beyond), uniform over the allowed range.
    if out_of_view:
        bearing = float(rng.choice([-1.0, 1.0]) * rng.uniform(half + np.radians(5), np.pi))
    else:
        bearing = float(rng.uniform(-1.0, 1.0) * (half - np.radians(5)))
    start_yaw = float(wrap_angle(a - bearing))
    img = world.render(goal[0], goal[1], goal_yaw, cfg.width, cfg.height, cfg.hfov_deg)
    return {
        "episode": index, "start_x_m": start[0], "start_y_m": start[1], "start_yaw_rad": start_yaw,
        "goal_x_m": goal[0], "goal_y_m": goal[1], "goal_yaw_rad": goal_yaw, "goal_dist_m": d,
        "goal_bearing_rad": bearing, "goal_in_view": not out_of_view,
        "shortest_path_m": path_length_m(path), "goal_jpeg": encode_jpeg(img),
    }


def make_episodes(cfg: EpisodeConfig) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The episode table and its metadata (pure: no files)."""
    cfg.validate()
    world = build_world(cfg.seed, cfg.profile)
    # Exactly round(frac * n) episodes start with the goal out of view, dealt by a permutation.
    n_out = round(cfg.out_of_view_frac * cfg.n)
    out = np.random.default_rng([cfg.seed, 1 << 21]).permutation(np.arange(cfg.n) < n_out)
    rows = [_one_episode(world, cfg, i, bool(out[i])) for i in range(cfg.n)]
    df = pd.DataFrame(rows)
    deal = np.resize(np.array(_MODALITIES, np.int8), cfg.n)
    df.insert(1, "modality", np.random.default_rng([cfg.seed, 1 << 20]).permutation(deal))
    meta = {
        "episodes_version": EPISODES_VERSION, "world_version": WORLD_VERSION, "seed": cfg.seed,
        "world_seed": world.seed, "world_fingerprint": world_fingerprint(world),
        "config": asdict(cfg), "hfov_deg": cfg.hfov_deg,
    }
    return df, meta


def records(df: pd.DataFrame) -> list[dict[str, Any]]:
    """The rows of a table as plain dicts (what the simulator loop takes)."""
    return [{str(k): v for k, v in r.items()} for r in df.to_dict("records")]


def write_episodes(df: pd.DataFrame, meta: dict[str, Any], path: Path) -> None:
    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({META_KEY: json.dumps(meta, sort_keys=True)})
    write_atomic(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def read_episodes(path: str | Path,
                  check_images: bool = True) -> tuple[pd.DataFrame, dict[str, Any], World]:
    """Episodes, their metadata and the rebuilt world; refuses a file of another world."""
    path = Path(path)
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise GemNavDataError(f"{path}: not a readable episode file ({exc}); make one with "
                              "`gemnav-sim episodes --seed S --n N --out FILE`") from exc
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise GemNavDataError(f"{path}: no `gemnav_sim` metadata: not a gemnav-sim episode file; "
                              "make one with `gemnav-sim episodes`")
    meta = json.loads(raw)
    regen = f"regenerate it with `gemnav-sim episodes --seed {meta.get('seed')} --out {path}`"
    if meta.get("world_version") != WORLD_VERSION:
        raise GemNavDataError(
            f"{path}: episodes made in world version {meta.get('world_version')!r}, this "
            f"simulator renders world version {WORLD_VERSION}; {regen}")
    cfg = EpisodeConfig(**meta["config"])
    if cfg.seed != meta["seed"] or world_seed(cfg.seed) != meta["world_seed"]:
        raise GemNavDataError(
            f"{path}: recorded seed {meta['seed']} / world seed {meta['world_seed']} do not "
            f"match the config's seed {cfg.seed} (world seed {world_seed(cfg.seed)}); {regen}")
    world = build_world(cfg.seed, cfg.profile)
    fp = world_fingerprint(world)
    if fp != meta["world_fingerprint"]:
        raise GemNavDataError(
            f"{path}: world seed {meta['world_seed']} rebuilds world {fp} here, the file was made "
            f"in world {meta['world_fingerprint']}; {regen}")
    df = table.to_pandas()
    if check_images:
        for row in df.itertuples():
            img = world.render(row.goal_x_m, row.goal_y_m, row.goal_yaw_rad, cfg.width,
                               cfg.height, cfg.hfov_deg)
            if encode_jpeg(img) != row.goal_jpeg:
                raise GemNavDataError(
                    f"{path}: episode {row.episode}'s goal image is not world seed "
                    f"{meta['world_seed']}'s view at its goal pose (seed {meta['seed']}); {regen}")
    return df, meta, world
