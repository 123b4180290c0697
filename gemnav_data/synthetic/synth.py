"""``gemnav-data synth``: synthetic SCAND-/TokenWalker-like recordings, the embedded default.

Each recording is a scripted motion (:mod:`gemnav_data.synthetic.motion`) through its own
procedural world (:mod:`gemnav_data.synthetic.world`), written with the real corpus's topic names
and message types (:mod:`gemnav_data.synthetic.bagwrite`):

- ``scand-spot`` (ROS1 ``.bag``): ``/image_raw/compressed`` at 25 Hz, ``/odom`` at 50 Hz;
- ``scand-jackal`` (ROS1 ``.bag``): ``/camera/rgb/image_raw/compressed`` at 30.9 Hz,
  ``/jackal_velocity_controller/odom`` at 50 Hz;
- ``tokenwalker`` (ROS2 bag folder, MCAP storage): ``/camera/color/image_raw/compressed`` at
  2 Hz, ``/odom`` at 20 Hz (``/pose`` when ``--pose-type`` is a PoseStamped kind).

Images are sensor_msgs/CompressedImage JPEGs; poses nav_msgs/Odometry unless ``--pose-type``.
As on the real robots, header stamps are capture times and receive (bag) times are later by a
jittered latency; a ``gap`` segment of the motion records nothing, so extraction cuts there.
The SCAND profiles add a slow distractor camera topic, as the real bags carry more cameras.
Beside the recordings, ``synth_<robot>.json`` lists each one's world (seed and config), motion
seed and gaps, so a closed-loop evaluation can rebuild the world a trajectory was recorded in.

Images are rendered and JPEG-encoded lazily while the writer streams, so a 1280x720 recording
never sits in memory. Same arguments give byte-identical files.
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
import zlib
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import write_json_atomic
from gemnav_data.geometry import rpy_to_quat
from gemnav_data.synthetic.bagwrite import (
    FORMATS,
    Format,
    ImageSample,
    PoseSample,
    PoseType,
    write_recording,
)
from gemnav_data.synthetic.motion import MotionConfig, Trajectory, scripted_motion
from gemnav_data.synthetic.world import Style, World, WorldConfig

JPEG_QUALITY = 90
# Recordings start at a fixed ROS time (the SCAND collection week, Nov 2021), one hour apart.
EPOCH_NS = 1_636_140_000 * 1_000_000_000
POSE_TYPES: tuple[PoseType, ...] = ("odometry", "pose_stamped", "pose_cov")


@dataclass(frozen=True)
class SynthProfile:
    """What a synthetic recording of one robot looks like."""

    name: str
    robot: str  # file names: synth_<robot>_000.bag
    fmt: Format
    image_topic: str
    pose_topic: str
    camera_hz: float
    pose_hz: float
    # Receive time = header stamp + latency drawn uniformly from this range (s). Each range is
    # under half the stream's period, so receive order equals capture order within a topic.
    image_latency_s: tuple[float, float]
    pose_latency_s: tuple[float, float]
    cruise_speed_mps: tuple[float, float]
    hfov_deg: float
    camera_height_m: float
    style: Style
    # Gait roll/pitch amplitude (rad) while walking: legged robots rock, wheeled ones do not.
    sway_rad: float = 0.0
    pose_topic_stamped: str = ""  # topic used when --pose-type is not odometry
    distractor_topic: str = ""  # another camera, at distractor_hz, that extraction must ignore
    distractor_hz: float = 1.0


PROFILES: dict[str, SynthProfile] = {
    "scand-spot": SynthProfile(
        "scand-spot", "spot", "ros1", "/image_raw/compressed", "/odom",
        camera_hz=25.0, pose_hz=50.0, image_latency_s=(0.03, 0.045),
        pose_latency_s=(0.002, 0.008), cruise_speed_mps=(0.9, 1.4), hfov_deg=90.0,
        camera_height_m=0.7, style="campus", sway_rad=0.015,
        distractor_topic="/spot/camera/frontleft/image/compressed",
    ),
    "scand-jackal": SynthProfile(
        "scand-jackal", "jackal", "ros1", "/camera/rgb/image_raw/compressed",
        "/jackal_velocity_controller/odom", camera_hz=30.9, pose_hz=50.0,
        image_latency_s=(0.035, 0.05), pose_latency_s=(0.001, 0.006),
        cruise_speed_mps=(1.0, 1.8), hfov_deg=90.0, camera_height_m=0.6, style="campus",
        distractor_topic="/left/image_color/compressed",
    ),
    "tokenwalker": SynthProfile(
        "tokenwalker", "tokenwalker", "ros2-mcap", "/camera/color/image_raw/compressed", "/odom",
        camera_hz=2.0, pose_hz=20.0, image_latency_s=(0.05, 0.12),
        pose_latency_s=(0.002, 0.01), cruise_speed_mps=(0.6, 1.1), hfov_deg=69.0,
        camera_height_m=0.75, style="yard", sway_rad=0.015, pose_topic_stamped="/pose",
    ),
}


@dataclass(frozen=True)
class SynthConfig:
    """One ``synth`` run; :meth:`validate` reports every problem at once."""

    out_dir: Path
    profile: str
    n_bags: int = 3
    duration_s: float = 75.0
    width: int = 96
    height: int = 54
    seed: int = 0
    fmt: str | None = None  # None: the profile's format
    pose_type: str = "odometry"
    overwrite: bool = False

    def validate(self) -> None:
        problems = []
        if self.profile not in PROFILES:
            known = ", ".join(PROFILES)
            problems.append(f"profile {self.profile!r} unknown; choose one of {known}")
        if self.n_bags < 1:
            problems.append(f"--bags must be >= 1, got {self.n_bags}")
        if not self.duration_s >= 5.0:
            problems.append(f"--duration-s must be >= 5, got {self.duration_s}")
        if self.width < 8 or self.height < 8:
            problems.append(f"--width/--height must be >= 8, got {self.width}x{self.height}")
        if self.fmt is not None and self.fmt not in FORMATS:
            problems.append(f"--format {self.fmt!r} unknown; choose one of {', '.join(FORMATS)}")
        if self.pose_type not in POSE_TYPES:
            problems.append(f"--pose-type {self.pose_type!r} unknown; choose one of {POSE_TYPES}")
        if self.seed < 0:
            problems.append(f"--seed must be >= 0, got {self.seed}")
        if problems:
            raise GemNavDataError("synth: " + "; ".join(problems))


def _file_name(robot: str, index: int, fmt: str) -> str:
    stem = f"synth_{robot}_{index:03d}"
    if fmt in ("ros1",):
        return stem + ".bag"
    if fmt.startswith("mcap"):
        return stem + ".mcap"
    return stem  # a ROS2 bag is a folder


def _bag_seeds(seed: int, profile: str, index: int) -> tuple[int, int, int]:
    """World, motion and clock seeds of one recording (stable across runs and machines)."""
    state = np.random.SeedSequence([seed, zlib.crc32(profile.encode()), index]).generate_state(3)
    return int(state[0]), int(state[1]), int(state[2])


@dataclass(frozen=True)
class BagPlan:
    """Everything one recording is made of, before any I/O."""

    world: World
    motion: Trajectory
    motion_seed: int
    clock_seed: int
    start_ns: int


def plan_bag(profile: SynthProfile, seed: int, index: int, duration_s: float) -> BagPlan:
    """The world and motion of recording ``index`` of a profile (pure; no files)."""
    world_seed, motion_seed, clock_seed = _bag_seeds(seed, profile.name, index)
    world = World(world_seed, WorldConfig(camera_height_m=profile.camera_height_m,
                                          style=profile.style))
    cfg = MotionConfig(cruise_speed_mps=profile.cruise_speed_mps,
                       arena_radius_m=0.6 * world.config.field_radius_m)
    motion = scripted_motion(motion_seed, duration_s, cfg, world.clearance_m)
    return BagPlan(world, motion, motion_seed, clock_seed, EPOCH_NS + index * 3_600_000_000_000)


def _stream_times(motion: Trajectory, rate_hz: float, latency_s: tuple[float, float],
                  rng: np.random.Generator, jitter_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Capture times (s, recorded spans only) and latencies (s) of one periodic stream."""
    period = 1.0 / rate_hz
    t = rng.uniform(0.0, period) + np.arange(int(motion.duration_s * rate_hz) + 1) * period
    t = t + rng.normal(0.0, jitter_s, t.size)
    t = t[(t >= 0.0) & (t <= motion.duration_s)]
    t = np.sort(t[motion.recorded(t)])
    return t, rng.uniform(*latency_s, t.size)


def _ns(start_ns: int, t_s: np.ndarray) -> np.ndarray:
    return start_ns + np.round(t_s * 1e9).astype(np.int64)


def _poses(plan: BagPlan, profile: SynthProfile, t: np.ndarray, lat: np.ndarray,
           rng: np.random.Generator) -> Iterator[PoseSample]:
    """Pose samples in receive order (the arrays are computed up front, messages streamed)."""
    st = plan.motion.state(t)
    # Gait sway, scaled by how fast the robot walks, so a standing robot is still.
    gait = np.clip(np.abs(st.speed_mps) / 0.5, 0.0, 1.0) * profile.sway_rad
    phase = rng.uniform(0.0, 2.0 * np.pi, 2)
    roll = gait * np.sin(2.0 * np.pi * 1.8 * t + phase[0])
    pitch = 0.5 * gait * np.sin(2.0 * np.pi * 3.6 * t + phase[1])
    z = 0.3 * gait * np.sin(2.0 * np.pi * 3.6 * t + phase[1])
    q = rpy_to_quat(roll, pitch, st.yaw_rad)
    stamp, recv = _ns(plan.start_ns, t), _ns(plan.start_ns, t + lat)
    for i in np.argsort(recv, kind="stable"):
        yield PoseSample(int(recv[i]), int(stamp[i]),
                         (float(st.x_m[i]), float(st.y_m[i]), float(z[i])),
                         (float(q[i, 0]), float(q[i, 1]), float(q[i, 2]), float(q[i, 3])))


def _images(plan: BagPlan, t: np.ndarray, lat: np.ndarray, width: int, height: int,
            hfov_deg: float, grey: bool = False) -> Iterator[ImageSample]:
    """Rendered, JPEG-encoded images in receive order, one at a time."""
    st = plan.motion.state(t)
    stamp, recv = _ns(plan.start_ns, t), _ns(plan.start_ns, t + lat)
    for i in np.argsort(recv, kind="stable"):
        img = plan.world.render(float(st.x_m[i]), float(st.y_m[i]), float(st.yaw_rad[i]),
                                width, height, hfov_deg)
        if grey:
            img = np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), np.uint8)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise GemNavDataError(f"synth: JPEG encoding failed for a {width}x{height} frame")
        yield ImageSample(int(recv[i]), int(stamp[i]), buf.tobytes())


def _write_one(path: Path, plan: BagPlan, profile: SynthProfile, cfg: SynthConfig,
               fmt: Format) -> dict[str, object]:
    rng = np.random.default_rng(plan.clock_seed)
    t_pose, lat_pose = _stream_times(plan.motion, profile.pose_hz, profile.pose_latency_s,
                                     rng, jitter_s=0.0)
    t_img, lat_img = _stream_times(plan.motion, profile.camera_hz, profile.image_latency_s,
                                   rng, jitter_s=0.0005)
    poses = _poses(plan, profile, t_pose, lat_pose, rng)
    extra = {}
    if profile.distractor_topic:
        t_d, lat_d = _stream_times(plan.motion, profile.distractor_hz, (0.02, 0.04), rng, 0.0)
        extra[profile.distractor_topic] = _images(plan, t_d, lat_d, cfg.width, cfg.height,
                                                  120.0, grey=True)
    pose_topic = profile.pose_topic
    if cfg.pose_type != "odometry" and profile.pose_topic_stamped:
        pose_topic = profile.pose_topic_stamped
    write_recording(
        path, fmt, image_topic=profile.image_topic, pose_topic=pose_topic, poses=poses,
        images=_images(plan, t_img, lat_img, cfg.width, cfg.height, profile.hfov_deg),
        pose_type=cfg.pose_type, extra_topics=extra,  # type: ignore[arg-type]
    )
    return {
        "world": plan.world.to_dict(), "motion_seed": plan.motion_seed,
        "start_ns": plan.start_ns, "gaps_s": [list(g) for g in plan.motion.gaps_s()],
        "n_images": int(t_img.size), "n_poses": int(t_pose.size), "pose_topic": pose_topic,
    }


def synth_corpus(out_dir: str | Path, profile: str, n_bags: int = 3, duration_s: float = 75.0,
                 width: int = 96, height: int = 54, seed: int = 0, fmt: str | None = None, *,
                 pose_type: str = "odometry", overwrite: bool = False,
                 log: bool = False) -> list[Path]:
    """Write ``n_bags`` recordings of ``profile`` into ``out_dir``; returns their paths.

    Refuses (listing every clash) when a target exists, unless ``overwrite``. Each recording
    is written under a temporary folder in ``out_dir`` and renamed into place when complete.
    """
    cfg = SynthConfig(Path(out_dir), profile, n_bags, duration_s, width, height, seed, fmt,
                      pose_type, overwrite)
    cfg.validate()
    prof = PROFILES[profile]
    fmt_used: Format = (cfg.fmt or prof.fmt)  # type: ignore[assignment]
    out = cfg.out_dir
    targets = [out / _file_name(prof.robot, i, fmt_used) for i in range(n_bags)]
    index_path = out / f"synth_{prof.robot}.json"
    clashes = [p for p in [*targets, index_path] if p.exists()]
    if clashes and not overwrite:
        raise GemNavDataError(
            f"synth: {len(clashes)} output(s) exist already: "
            + ", ".join(str(p) for p in clashes) + "; pass --overwrite to replace them"
        )
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".synth-tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    entries = []
    try:
        for i, target in enumerate(targets):
            t0 = time.perf_counter()
            plan = plan_bag(prof, seed, i, duration_s)
            staged = tmp / target.name
            info = _write_one(staged, plan, prof, cfg, fmt_used)
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
            os.replace(staged, target)
            entries.append({"file": target.name, **info})
            if log:
                print(f"synth: wrote {target} ({info['n_images']} images, {info['n_poses']} "
                      f"poses, {time.perf_counter() - t0:.1f} s)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    settings = asdict(replace(prof, fmt=fmt_used))
    write_json_atomic({
        "profile": settings, "seed": seed, "duration_s": duration_s, "width": width,
        "height": height, "pose_type": pose_type, "jpeg_quality": JPEG_QUALITY,
        "recordings": entries,
    }, index_path)
    return targets


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--profile", required=True, choices=sorted(PROFILES),
                        help="which corpus the recordings imitate")
    parser.add_argument("--bags", type=int, default=3, help="number of recordings (default 3)")
    parser.add_argument("--duration-s", type=float, default=75.0,
                        help="length of each recording in seconds (default 75)")
    parser.add_argument("--width", type=int, default=96, help="image width (default 96)")
    parser.add_argument("--height", type=int, default=54, help="image height (default 54)")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument("--format", choices=FORMATS, default=None,
                        help="container (default: ros1 for scand-*, ros2-mcap for tokenwalker)")
    parser.add_argument("--pose-type", choices=POSE_TYPES, default="odometry",
                        help="pose message type (default odometry)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def run(args: argparse.Namespace) -> int:
    paths = synth_corpus(args.out, args.profile, args.bags, args.duration_s, args.width,
                         args.height, args.seed, args.format, pose_type=args.pose_type,
                         overwrite=args.overwrite, log=True)
    print(f"synth: {len(paths)} {args.profile} recording(s) in {args.out}")
    return 0
