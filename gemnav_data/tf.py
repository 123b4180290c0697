"""Poses from ``/tf``: the transform ``parent -> child`` composed through the tf tree.

Many bags carry the robot's pose only as ``tf2_msgs/TFMessage`` (``odom -> base_link``), not as
an Odometry topic. With ``--pose-topic /tf --tf-parent odom --tf-child base_link`` (or the
profile keys ``tf_parent`` / ``tf_child``), extraction reads ``/tf`` and ``/tf_static`` and
every image gets the pose of ``child`` in ``parent``:

- Each transform ``header.frame_id -> child_frame_id`` (leading ``/`` stripped, as tf2 does)
  is an edge of the tree; ``/tf_static`` edges are constant, ``/tf`` edges are time series.
- ``chain`` finds the path from parent to child through any intermediate frames (walking an
  edge against its direction uses its inverse); a GemNavDataError lists the frames present when
  the two frames do not connect.
- ``poses_at``: each dynamic link of the chain is interpolated at the image stamp with
  :func:`gemnav_data.sync.interpolate` (position linear, orientation slerp, a sample on each
  side within ``sync_max_gap_s``), exactly as an Odometry topic is; an image is kept only if
  every dynamic link brackets it. The links are then composed in order.
- Stamps: header stamps, unless an image or a sample of a dynamic link in the chain has a zero
  header stamp; then receive time for both (never a mix of clocks), as for pose topics.

All transforms are kept in memory (8 numbers each, per edge), not the messages.
"""

from __future__ import annotations

from array import array
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from gemnav_data.errors import GemNavDataError
from gemnav_data.sync import Interpolated, interpolate, sort_dedupe

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
TF_STATIC_TOPIC = "/tf_static"
F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# (stamp_ns, parent, child, x, y, z, qx, qy, qz, qw)
Transform = tuple[int, str, str, float, float, float, float, float, float, float]


class TfMsg(NamedTuple):
    """One decoded TFMessage: receive time, whether from /tf_static, its transforms."""

    recv_ns: int
    static: bool
    transforms: list[Transform]


def frame_name(name: str) -> str:
    """A frame id as tf2 compares it: without a leading ``/``."""
    return name.lstrip("/")


def transforms_of(msg: Any) -> list[Transform]:
    """The transforms of a decoded TFMessage (tf2_msgs or the older tf/tfMessage)."""
    out: list[Transform] = []
    for ts in msg.transforms:
        st, tr = ts.header.stamp, ts.transform
        p, q = tr.translation, tr.rotation
        out.append(
            (
                int(st.sec) * 1_000_000_000 + int(st.nanosec),
                frame_name(str(ts.header.frame_id)),
                frame_name(str(ts.child_frame_id)),
                float(p.x), float(p.y), float(p.z),
                float(q.x), float(q.y), float(q.z), float(q.w),
            )
        )
    return out


class _Series:
    """The samples of one dynamic edge."""

    def __init__(self) -> None:
        self.stamp, self.recv, self.pose = array("q"), array("q"), array("d")


@dataclass(frozen=True)
class Link:
    parent: str
    child: str
    forward: bool  # walked parent -> child (else the inverse is used)
    static: bool


class TfBuffer:
    """Every transform of a recording's /tf and /tf_static, per edge."""

    def __init__(self) -> None:
        self.dynamic: dict[tuple[str, str], _Series] = {}
        self.static: dict[tuple[str, str], tuple[float, ...]] = {}
        self.n_transforms = 0

    def add(self, msg: TfMsg) -> None:
        for t in msg.transforms:
            self.n_transforms += 1
            edge = (t[1], t[2])
            if msg.static:
                self.static[edge] = t[3:]  # a later static transform replaces the earlier
                continue
            s = self.dynamic.get(edge)
            if s is None:
                s = self.dynamic[edge] = _Series()
            s.stamp.append(t[0])
            s.recv.append(msg.recv_ns)
            s.pose.extend(t[3:])

    def frames(self) -> list[str]:
        return sorted({f for e in (*self.dynamic, *self.static) for f in e})

    def chain(self, parent: str, child: str, where: str) -> list[Link]:
        """Links from ``parent`` to ``child``; a GemNavDataError lists the frames if none."""
        parent, child = frame_name(parent), frame_name(child)
        graph: dict[str, list[Link]] = {}
        edges = [(e, False) for e in self.dynamic] + [
            (e, True) for e in self.static if e not in self.dynamic
        ]
        for (a, b), static in edges:
            graph.setdefault(a, []).append(Link(a, b, True, static))
            graph.setdefault(b, []).append(Link(a, b, False, static))
        frames = self.frames()
        missing = [f for f in (parent, child) if f not in graph]
        if missing:
            raise GemNavDataError(
                f"{where}: tf frame(s) {missing} not in /tf or /tf_static; frames present: "
                f"{frames or 'none'}; pass --tf-parent/--tf-child naming two of them"
            )
        prev: dict[str, Link | None] = {parent: None}
        todo = deque([parent])
        while todo:  # breadth first: the shortest chain, deterministic (edges in file order)
            f = todo.popleft()
            for link in graph[f]:
                nxt = link.child if link.forward else link.parent
                if nxt not in prev:
                    prev[nxt] = link
                    todo.append(nxt)
        if child not in prev:
            reach = sorted(prev)
            raise GemNavDataError(
                f"{where}: no tf chain from {parent!r} to {child!r}: {parent!r} connects to "
                f"{reach}, the other frames present are {sorted(set(frames) - set(reach))}; "
                "pass --tf-parent/--tf-child naming frames of one tree"
            )
        links: list[Link] = []
        f = child
        while f != parent:
            step = prev[f]
            assert step is not None  # only the parent has no link before it
            links.append(step)
            f = step.parent if step.forward else step.child
        return links[::-1]


def chain_text(parent: str, links: list[Link]) -> str:
    names = [frame_name(parent)] + [lk.child if lk.forward else lk.parent for lk in links]
    return " -> ".join(names)


@dataclass(frozen=True)
class TfSync:
    """What extraction needs from a tf source, in place of a pose topic's arrays."""

    image_t: I64  # per image (all images read), the time used
    order: I64  # image indices sorted by time, one per distinct time
    n_image_duplicates: int
    n_image_out_of_order: int
    interp: Interpolated  # over ``order``
    stamp_source: str
    image_fallback: int
    pose_fallback: int
    n_link_samples: int
    link_duplicates: int
    link_out_of_order: int
    chain: str


def sync_tf(
    buf: TfBuffer, parent: str, child: str, img_header_ns: I64, img_recv_ns: I64,
    max_gap_ns: int, where: str,
) -> TfSync:
    """Poses of ``child`` in ``parent`` at the image times (see module doc)."""
    links = buf.chain(parent, child, where)
    series = [buf.dynamic[(lk.parent, lk.child)] for lk in links if not lk.static]
    img_h = np.asarray(img_header_ns, np.int64)
    link_h = [np.frombuffer(s.stamp, np.int64) for s in series]
    n_img0 = int(np.count_nonzero(img_h == 0))
    n_link0 = sum(int(np.count_nonzero(h == 0)) for h in link_h)
    receive = bool(n_img0 or n_link0)
    img_t = np.asarray(img_recv_ns, np.int64) if receive else img_h
    si = sort_dedupe(img_t)
    t = img_t[si.order]
    ok = np.ones(len(t), dtype=bool)
    xyz = np.zeros((len(t), 3))
    quat = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (len(t), 1))
    n_samples = dups = ooo = 0
    dyn = iter(zip(series, link_h, strict=True))
    for lk in links:
        if lk.static:
            v = np.asarray(buf.static[(lk.parent, lk.child)], np.float64)
            lp, lq = np.broadcast_to(v[:3], (len(t), 3)), np.broadcast_to(v[3:], (len(t), 4))
        else:
            s, h = next(dyn)
            ts = np.frombuffer(s.recv, np.int64) if receive else h
            pose = np.frombuffer(s.pose, np.float64).reshape(-1, 7)
            sp = sort_dedupe(ts)
            n_samples, dups, ooo = n_samples + len(ts), dups + sp.n_duplicates, ooo + (
                sp.n_out_of_order
            )
            q = pose[sp.order, 3:]
            q = q / np.linalg.norm(q, axis=-1, keepdims=True)
            li = interpolate(t, ts[sp.order], pose[sp.order, :3], q, max_gap_ns)
            lp, lq = np.full((len(t), 3), np.nan), np.full((len(t), 4), np.nan)
            lp[li.ok], lq[li.ok] = li.xyz_m, li.quat_xyzw
            ok &= li.ok
        if not lk.forward:
            lp, lq = _inverse(lp, lq)
        xyz, quat = xyz + _rotate(quat, lp), _qmul(quat, lq)
    return TfSync(
        image_t=img_t, order=si.order, n_image_duplicates=si.n_duplicates,
        n_image_out_of_order=si.n_out_of_order,
        interp=Interpolated(ok=ok, xyz_m=xyz[ok], quat_xyzw=quat[ok]),
        stamp_source="receive" if receive else "header",
        image_fallback=n_img0, pose_fallback=n_link0, n_link_samples=n_samples,
        link_duplicates=dups, link_out_of_order=ooo, chain=chain_text(parent, links),
    )


def _qmul(a: F64, b: F64) -> F64:
    """Hamilton products a*b of (n, 4) xyzw quaternions."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def _rotate(q: F64, v: F64) -> F64:
    """Vectors v (n, 3) rotated by unit quaternions q (n, 4)."""
    u, w = q[..., :3], q[..., 3:]
    c = np.cross(u, v)
    return v + 2.0 * (w * c + np.cross(u, c))


def _inverse(p: F64, q: F64) -> tuple[F64, F64]:
    qi = q * np.array([-1.0, -1.0, -1.0, 1.0])
    return -_rotate(qi, p), qi

