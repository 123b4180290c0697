"""Synchronisation of images with poses (pure numpy).

1. ``choose_stamps_pair``: each message's time is its header stamp. When any message of EITHER
   stream has a zero header stamp (the recorder left it unset), both streams use receive time
   for every message: header stamps of one stream are never paired with receive stamps of the
   other (their clocks and latencies differ). The zero stamps are counted per stream.
2. ``sort_dedupe``: stamps sorted per topic (bags are in receive order, header stamps need not
   be); equal stamps keep the first message received, the others are counted as duplicates.
3. ``interpolate``: the pose at each image stamp, position linear and orientation by slerp,
   between the pose samples on either side. An image is dropped (and counted) unless a pose
   sample lies on each side within ``max_gap_ns``; an exact match needs only itself.
4. ``decimate``: frames at the profile rate: for each tick of a ``rate_hz`` grid starting at
   the first stamp, the frame nearest the tick; a camera slower than the rate keeps every
   frame. Kept frames are then unevenly spaced (a 25 Hz camera at 20 Hz gives 40 and 80 ms
   steps), which is why the build places waypoints at exact times, not frame counts.
   The grid restarts after every time gap, so no arithmetic ever spans a clock jump.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gemnav_data.geometry import slerp

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]
def choose_stamps_pair(img_header_ns: I64, img_recv_ns: I64, pose_header_ns: I64,
                       pose_recv_ns: I64) -> tuple[I64, I64, str, int, int]:
    """(image times, pose times, "header" | "receive", zero image stamps, zero pose stamps)."""
    img_h = np.asarray(img_header_ns, dtype=np.int64)
    pose_h = np.asarray(pose_header_ns, dtype=np.int64)
    n_img, n_pose = int(np.count_nonzero(img_h == 0)), int(np.count_nonzero(pose_h == 0))
    if n_img or n_pose:
        return (np.asarray(img_recv_ns, dtype=np.int64), np.asarray(pose_recv_ns, np.int64),
                "receive", n_img, n_pose)
    return img_h, pose_h, "header", 0, 0


def choose_stamps(header_ns: I64, recv_ns: I64) -> tuple[I64, int]:
    """Header stamps, receive times where the header stamp is 0; and how many fell back."""
    header_ns = np.asarray(header_ns, dtype=np.int64)
    fallback = header_ns == 0
    return np.where(fallback, np.asarray(recv_ns, dtype=np.int64), header_ns), int(fallback.sum())


@dataclass(frozen=True)
class Sorted:
    """Indices into the original message arrays, sorted by stamp, one per distinct stamp."""

    order: I64
    n_duplicates: int
    n_out_of_order: int  # messages whose stamp is earlier than the one received before


def sort_dedupe(stamp_ns: I64) -> Sorted:
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    order = np.argsort(stamp_ns, kind="stable")  # stable: the first received of equals wins
    s = stamp_ns[order]
    first = np.ones(len(s), dtype=bool)
    first[1:] = s[1:] != s[:-1]
    return Sorted(
        order=order[first].astype(np.int64),
        n_duplicates=int((~first).sum()),
        n_out_of_order=int(np.sum(stamp_ns[1:] < stamp_ns[:-1])),
    )


@dataclass(frozen=True)
class Interpolated:
    ok: NDArray[np.bool_]  # per image: bracketed by pose samples within the gap bound
    xyz_m: F64  # (n_ok, 3)
    quat_xyzw: F64  # (n_ok, 4)


def interpolate(
    image_ns: I64, pose_ns: I64, xyz_m: F64, quat_xyzw: F64, max_gap_ns: int
) -> Interpolated:
    """Poses at sorted image stamps from sorted, distinct pose stamps (see module doc)."""
    image_ns = np.asarray(image_ns, dtype=np.int64)
    pose_ns = np.asarray(pose_ns, dtype=np.int64)
    n = len(pose_ns)
    if n == 0:
        return Interpolated(np.zeros(len(image_ns), bool), np.zeros((0, 3)), np.zeros((0, 4)))
    right = np.searchsorted(pose_ns, image_ns, side="left")  # first pose stamp >= image stamp
    r = np.minimum(right, n - 1)
    exact = (right < n) & (pose_ns[r] == image_ns)
    left = np.where(exact, r, right - 1)
    inside = (left >= 0) & (right < n)
    lc, rc = np.clip(left, 0, n - 1), r
    ok = exact | (
        inside & (image_ns - pose_ns[lc] <= max_gap_ns) & (pose_ns[rc] - image_ns <= max_gap_ns)
    )
    lc, rc, t = lc[ok], np.where(exact, r, rc)[ok], image_ns[ok]
    span = (pose_ns[rc] - pose_ns[lc]).astype(np.float64)
    u = np.where(
        span > 0, (t - pose_ns[lc]).astype(np.float64) / np.where(span > 0, span, 1.0), 0.0
    )
    xyz = xyz_m[lc] + u[:, None] * (xyz_m[rc] - xyz_m[lc])
    quat = slerp(quat_xyzw[lc], quat_xyzw[rc], u)
    return Interpolated(ok=ok, xyz_m=xyz, quat_xyzw=quat)


def decimate(stamp_ns: I64, rate_hz: float, max_gap_ns: int | None = None) -> NDArray[np.bool_]:
    """Keep mask over sorted stamps: the frame nearest each tick of a ``rate_hz`` grid.

    The grid starts at the first stamp. A camera faster than the rate keeps ``rate_hz`` frames
    per second on average (a 30.9 Hz Jackal camera keeps 20 of every 30.9 frames, not every
    other one as keeping a frame only when a full period has passed would), so ``sigma_frames``
    spans the same time on every robot on average; single steps are uneven (a 25 Hz camera
    gives 40 and 80 ms), which is why waypoints are placed at exact times (sampling.py). A
    camera slower than the rate keeps every frame.

    With ``max_gap_ns``, the stamps are first cut where consecutive ones are further apart
    (the trajectory is cut there anyway) and each run gets its own grid, so the work never
    spans a gap: a clock that jumps from 1970 to 2023 costs nothing. Ticks are made in chunks,
    so memory stays bounded by ``_TICK_CHUNK`` whatever the span.
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    keep = np.zeros(len(stamp_ns), dtype=bool)
    if len(stamp_ns) == 0:
        return keep
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive finite number, got {rate_hz!r}")
    bounds = [0, len(stamp_ns)]
    if max_gap_ns is not None:
        cuts = np.flatnonzero(np.diff(stamp_ns) > max_gap_ns) + 1
        bounds = [0, *cuts.tolist(), len(stamp_ns)]
    for a, b in itertools.pairwise(bounds):
        _decimate_run(stamp_ns[a:b], rate_hz, keep[a:b])
    return keep


_TICK_CHUNK = 1 << 20


def _decimate_run(stamp_ns: I64, rate_hz: float, keep: NDArray[np.bool_]) -> None:
    """Set ``keep`` (a view) for one run of stamps on its own grid."""
    period_ns = 1e9 / rate_hz
    # Ticks up to a quarter period past the last stamp, so a jittered last frame keeps its own.
    n_ticks = int(np.floor(float(stamp_ns[-1] - stamp_ns[0]) / period_ns + 0.25)) + 1
    last = len(stamp_ns) - 1
    for k0 in range(0, n_ticks, _TICK_CHUNK):
        k = np.arange(k0, min(k0 + _TICK_CHUNK, n_ticks))
        ticks = stamp_ns[0] + np.round(k * period_ns).astype(np.int64)
        right = np.clip(np.searchsorted(stamp_ns, ticks, side="left"), 0, last)
        left = np.maximum(right - 1, 0)
        nearer_left = (ticks - stamp_ns[left]) <= (stamp_ns[right] - ticks)
        keep[np.where(nearer_left, left, right)] = True
