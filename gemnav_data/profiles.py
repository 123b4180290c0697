"""Corpus profiles: which topics hold images and poses, and the corpus's rates.

A profile is data (``recipes/corpora/<name>.toml``), not code. A user with another robot
writes a profile, or passes ``--image-topic`` / ``--pose-topic`` to ``extract``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from gemnav_data import splits
from gemnav_data.errors import GemNavDataError
from gemnav_data.recipes import RECIPES_DIR, Range, check_settings, read_toml

CORPORA_DIR = RECIPES_DIR / "corpora"


@dataclass(frozen=True)
class RobotTopics:
    """One robot variant of a corpus: candidate topics, tried in order (first present wins)."""

    name: str
    image_topics: tuple[str, ...]
    pose_topics: tuple[str, ...]


@dataclass(frozen=True)
class CorpusProfile:
    """Everything extraction and manifest building need to know about a corpus."""

    name: str
    robots: tuple[RobotTopics, ...]
    # Frames are kept at this rate (Hz); a slower camera keeps every image.
    rate_hz: float = 20.0
    # Waypoint spacing sigma in frames: waypoints at t + k*sigma, k = 1..8.
    sigma_frames: int = 4
    # An image needs a pose sample on each side no further than this (s) to be interpolated.
    sync_max_gap_s: float = 0.25
    # A trajectory is cut where consecutive kept frames are further apart than this (s).
    max_time_gap_s: float = 1.0
    # ... or where the pose moves faster than the robot can (m/s).
    max_speed_mps: float = 4.0
    # A segment shorter than this many frames is dropped (and counted).
    min_frames: int = 2
    # Whether the whole corpus is validation-only (e.g. TokenWalker, the OOD set).
    val_only: bool = False
    # A JPEG whose header claims a side larger than this (px) is counted corrupt and dropped.
    max_image_side_px: int = 8192
    # Regex deriving a bag's route (its split group under split_by = "route") from its name:
    # named group `route`, or `from` and `to` (direction-insensitive); see splits.py.
    split_group: str = ""
    # With a tf pose topic (tf2_msgs/TFMessage on /tf): the pose is child's in parent's frame.
    tf_parent: str = ""
    tf_child: str = ""
    source_file: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def with_topics(
        self, image_topic: str | None, pose_topic: str | None,
        tf_parent: str | None = None, tf_child: str | None = None,
    ) -> CorpusProfile:
        """The profile with its candidates (and tf frames) replaced by CLI overrides."""
        base = self
        if tf_parent or tf_child:
            base = replace(
                self, tf_parent=tf_parent or self.tf_parent, tf_child=tf_child or self.tf_child
            )
        if image_topic is None and pose_topic is None:
            return base
        robots = tuple(
            RobotTopics(
                name=r.name,
                image_topics=(image_topic,) if image_topic else r.image_topics,
                pose_topics=(pose_topic,) if pose_topic else r.pose_topics,
            )
            for r in base.robots
        )
        return replace(base, robots=robots)


_PROFILE_KEYS = {f.name for f in fields(CorpusProfile)} - {"robots", "source_file", "extra"}
# Bounds of every numeric setting: past these a value is a typo, not a robot (a 1e9 Hz rate
# or an infinite gap would overflow the decimation grid).
PROFILE_RANGES: dict[str, Range] = {
    "rate_hz": (1e-3, 1000.0),
    "sigma_frames": (1, 1000),
    "sync_max_gap_s": (1e-6, 60.0),
    "max_time_gap_s": (1e-3, 3600.0),
    "max_speed_mps": (1e-3, 1000.0),
    "min_frames": (1, 1_000_000),
    "max_image_side_px": (16, 65535),
}
_ROBOT_KEYS = {"name", "image_topics", "pose_topics"}


def available_profiles() -> list[str]:
    """Names of the profiles shipped under recipes/corpora."""
    return sorted(p.stem for p in CORPORA_DIR.glob("*.toml"))


def load_profile(name_or_path: str | Path) -> CorpusProfile:
    """Load a corpus profile by name (``scand``) or by path to a TOML file.

    Every problem in the file is reported at once, with the valid keys.
    """
    path = Path(name_or_path)
    if not path.suffix:
        path = CORPORA_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise GemNavDataError(
            f"corpus profile {name_or_path!r} not found (looked for {path}); "
            f"shipped profiles: {', '.join(available_profiles())}, or pass a path to a .toml file"
        )
    return profile_from_dict(read_toml(path, "corpus profile"), source=str(path))


def profile_from_dict(raw: dict[str, Any], source: str = "<dict>") -> CorpusProfile:
    """Validate a profile mapping; raise one error listing every problem."""
    problems: list[str] = []
    unknown = sorted(set(raw) - _PROFILE_KEYS - {"robots", "notes"})
    if unknown:
        valid = sorted(_PROFILE_KEYS | {"robots"})
        problems.append(f"unknown key(s) {unknown}; valid keys: {valid}")
    if "name" not in raw:
        problems.append("missing key 'name'")
    robots_raw = raw.get("robots", [])
    if not isinstance(robots_raw, list) or not robots_raw:
        problems.append("needs at least one [[robots]] table with image_topics and pose_topics")
        robots_raw = []
    robots: list[RobotTopics] = []
    for i, r in enumerate(robots_raw):
        if not isinstance(r, dict):
            problems.append(f"robots[{i}] must be a table with image_topics and pose_topics, "
                            f"got {r!r}")
            continue
        bad = sorted(set(r) - _ROBOT_KEYS)
        if bad:
            problems.append(f"robots[{i}]: unknown key(s) {bad}; valid: {sorted(_ROBOT_KEYS)}")
        img, pose = r.get("image_topics", []), r.get("pose_topics", [])
        if isinstance(img, str):
            img = [img]
        if isinstance(pose, str):
            pose = [pose]
        topics_ok = all(isinstance(x, list) and all(isinstance(t, str) and t for t in x)
                        for x in (img, pose))
        if not img or not pose or not topics_ok:
            problems.append(f"robots[{i}]: image_topics and pose_topics must be non-empty lists "
                            f"of topic names, got {img!r} and {pose!r}")
            continue
        robots.append(RobotTopics(str(r.get("name", f"robot{i}")), tuple(img), tuple(pose)))
    kwargs, bad_values = check_settings(
        CorpusProfile, {k: raw[k] for k in _PROFILE_KEYS if k in raw}, PROFILE_RANGES)
    problems += bad_values
    if "split_group" in kwargs:
        sg = kwargs["split_group"]
        why = splits.pattern_problem(sg) if isinstance(sg, str) else "split_group must be a string"
        problems += [why] if why else []
    if bool(kwargs.get("tf_parent")) != bool(kwargs.get("tf_child")):
        problems.append("tf_parent and tf_child are given together (the pose is the transform "
                        "parent -> child of a tf topic)")
    if problems:
        raise GemNavDataError(f"{source}: invalid corpus profile: " + "; ".join(problems))
    return CorpusProfile(robots=tuple(robots), source_file=source, **kwargs)
