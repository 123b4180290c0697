"""``gemnav-data extract``: recordings -> frame store of synchronised images and poses.

Per recording (in parallel over ``--workers`` processes), in ONE pass over the bag:
each JPEG payload is checked (header scan, no decode) and spooled byte for byte to a file in
``<corpus>/.tmp-spool-<bag>-<pid>/``; only stamps, image sizes and the pose arrays stay in
memory, so peak memory does not grow with image data. Then: stamps sorted and de-duplicated,
poses interpolated at image header stamps, frames decimated to the profile rate, segments cut
(time gaps, pose jumps, non-finite poses; not stops). Each segment's spooled files are renamed
into ``.tmp-<traj_id>-<pid>/frames/``, its ``poses.parquet`` written and the folder renamed
into place; then a completion marker ``.gemnav-bags/<bag>.json`` is written, which is what a
rerun checks to skip the bag. ``index.parquet`` (every bag with a marker) and the report
(``extract_report.json``) are written last, and only when their content changed, so a rerun
over complete bags rewrites nothing.

Exit status: 0 every recording extracted (or already up to date), 1 some were skipped (the
others are still written; the report says why), 2 usage or fatal error.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import re
import textwrap
from array import array
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gemnav_data import framestore as fs
from gemnav_data.bags import BadMsg, ImageMsg, Recording, detect_container, open_recording
from gemnav_data.concurrency import quiet_worker, store_lock
from gemnav_data.errors import EXIT_RUNTIME, GemNavDataError, write_failure
from gemnav_data.geometry import quat_normalize, quat_to_rpy
from gemnav_data.jpeg import MAX_IMAGE_BYTES, JpegError, encode_raw, jpeg_info
from gemnav_data.paths import refuse_inputs_inside_output, refuse_output_over_inputs
from gemnav_data.profiles import CorpusProfile, load_profile
from gemnav_data.progress import BagProgress
from gemnav_data.sync import Sorted, choose_stamps_pair, decimate, interpolate, sort_dedupe
from gemnav_data.tf import TF_TYPES, TfBuffer, TfMsg, sync_tf
from gemnav_data.trajectory import SegmentConfig, path_length_m, segment

# 2: the decimation grid restarts after every time gap; lying JPEG headers are corrupt.
EXTRACT_VERSION = 2
MARKER_DIR = ".gemnav-bags"
LOCK_FILE = ".gemnav-lock"  # held (flock) by the one extract writing into a corpus folder
SPOOL_PREFIX = f"{fs.TMP_PREFIX}spool-"
BAG_SUFFIXES = (".bag.active", ".bag", ".mcap", ".db3")
DROP_REASONS = (
    "bad_message",
    "duplicate_stamp",
    "corrupt_jpeg",
    "no_pose_within_bound",
    "decimated",
    "nonfinite_pose",
    "short_segment",
)

INDEX_SCHEMA = pa.schema(
    [
        ("traj_id", pa.string()),
        ("source", pa.string()),
        ("source_group", pa.string()),
        ("robot", pa.string()),
        ("n_frames", pa.int32()),
        ("duration_s", pa.float64()),
        ("path_length_m", pa.float64()),
        ("rate_hz", pa.float64()),
        # the rate the frames really have: ~rate_hz for a faster camera (the frame nearest each
        # tick is kept), the camera's own rate for a slower one
        ("mean_rate_hz", pa.float64()),
        ("corpus", pa.string()),
        ("profile", pa.string()),
        ("image_topic", pa.string()),
        ("image_msgtype", pa.string()),
        ("pose_topic", pa.string()),
        ("pose_msgtype", pa.string()),
        ("stamp_source", pa.string()),
        ("raw_encoded", pa.bool_()),
        ("first_stamp_ns", pa.int64()),
        ("last_stamp_ns", pa.int64()),
        ("sync_max_gap_s", pa.float64()),
        ("max_time_gap_s", pa.float64()),
        ("max_speed_mps", pa.float64()),
        ("min_frames", pa.int32()),
        ("sigma_frames", pa.int32()),
        ("val_only", pa.bool_()),
        ("settings_hash", pa.string()),
        ("extract_version", pa.int32()),
    ]
)


@dataclass(frozen=True)
class BagJob:
    path: Path
    source: str  # as given, relative where possible
    group: str  # traj_id prefix and source_group: unique in the corpus
    corpus: str
    corpus_dir: Path
    profile: CorpusProfile
    settings_hash: str
    overwrite: bool


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = "The report table it prints: " + TABLE_LEGEND
    parser.add_argument(
        "paths",
        nargs="+",
        metavar="PATH",
        help="recordings: ROS1 .bag, ROS2 bag folder, .mcap, image folder, or a folder of them",
    )
    parser.add_argument(
        "--corpus", required=True, help="corpus name: output goes to FRAMES/<corpus>/"
    )
    parser.add_argument(
        "--out", required=True, type=Path, metavar="FRAMES", help="frame store root"
    )
    parser.add_argument(
        "--profile", help="corpus profile name or .toml path (default: the corpus name)"
    )
    parser.add_argument(
        "--image-topic", help="image topic (default: the profile's first candidate present)"
    )
    parser.add_argument(
        "--pose-topic",
        help="pose topic; a tf topic such as /tf needs --tf-parent and --tf-child (default: the "
        "profile's first candidate present)",
    )
    parser.add_argument(
        "--tf-parent", metavar="FRAME",
        help="with a tf pose topic: the parent frame, e.g. odom (default: the profile's tf_parent)",
    )
    parser.add_argument(
        "--tf-child", metavar="FRAME",
        help="with a tf pose topic: the robot frame, e.g. base_link (default: the profile's "
        "tf_child)"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=min(4, os.cpu_count() or 1),
        help="recordings processed in parallel (processes; default %(default)s)",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="redo recordings already extracted"
    )
    parser.add_argument(
        "--engine", choices=("local", "ray"), default="local",
        help="local: --workers processes on this machine; ray: one task per recording on a Ray "
        "cluster (extra `ray`; --out must be a path every node shares)",
    )
    parser.add_argument("--ray-address", metavar="ADDR",
                        help="with --engine ray: the head's HOST:PORT (default: a local Ray)")


def run(args: argparse.Namespace) -> int:
    problems = []
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", args.corpus):
        problems.append(f"--corpus {args.corpus!r}: use letters, digits, '_', '.', '-'")
    if args.workers < 1:
        problems.append(f"--workers must be >= 1, got {args.workers}")
    missing = [p for p in args.paths if not Path(p).exists()]
    if missing:
        problems.append(f"no such file or folder: {', '.join(missing)}")
    if args.ray_address and args.engine != "ray":
        problems.append("--ray-address needs --engine ray")
    if bool(args.tf_parent) != bool(args.tf_child):
        problems.append("--tf-parent and --tf-child are given together")
    if problems:
        raise GemNavDataError("extract: " + "; ".join(problems))
    profile = load_profile(args.profile or args.corpus).with_topics(
        args.image_topic, args.pose_topic, args.tf_parent, args.tf_child
    )
    refuse_output_over_inputs(args.out, [("recording", p) for p in args.paths])
    recordings = expand_paths([Path(p) for p in args.paths])
    refuse_inputs_inside_output(args.out, [("recording", p) for p in recordings])
    refuse_frame_stores(recordings)
    corpus_dir = prepare_output(Path(args.out), args.corpus)
    shash = settings_hash(profile)
    jobs = [
        BagJob(p, src, grp, args.corpus, corpus_dir, profile, shash, args.overwrite)
        for p, src, grp in zip(recordings, _sources(recordings), _groups(recordings), strict=True)
    ]
    with store_lock(corpus_dir / LOCK_FILE, "gemnav-data extract"):
        if args.engine == "ray":
            from gemnav_data.ray_engine import run_jobs_ray

            rows = run_jobs_ray(jobs, args.ray_address)
        else:
            rows = run_jobs(jobs, args.workers)
        print(format_report(rows))  # before the index and report: a failed write still shows why
        n_traj = write_index(corpus_dir)
        report = {
            "corpus": args.corpus,
            "profile": profile.name,
            "settings_hash": shash,
            "extract_version": EXTRACT_VERSION,
            "trajectories_in_store": n_traj,
            "bags": rows,
        }
        _write_bytes_if_changed(
            (json.dumps(report, indent=2, sort_keys=True) + "\n").encode(),
            corpus_dir / fs.REPORT_FILE,
        )
    print(
        f"{corpus_dir}: {n_traj} trajectories in the index; report: {corpus_dir / fs.REPORT_FILE}"
    )
    return 1 if any(r["status"] == "skipped" for r in rows) else 0


def run_jobs(jobs: list[BagJob], workers: int) -> list[dict[str, Any]]:
    """Every job's report row, in job order, over up to ``workers`` processes; progress as
    each recording finishes (``progress.BagProgress``).

    On Ctrl-C the workers exit quietly (``quiet_worker``), queued bags are cancelled and the
    KeyboardInterrupt reaches the command (exit status 130); what was being written stays in
    temporary folders that the next run removes.
    """
    workers = min(workers, len(jobs))
    rows: list[dict[str, Any]] = [{} for _ in jobs]
    sizes = [_size(j.path) for j in jobs]
    with BagProgress(sizes) as progress:
        if workers <= 1:
            for i, j in enumerate(jobs):
                rows[i] = progress.done(process_bag(j, slot=0), sizes[i])
            return rows
        try:
            pool = ProcessPoolExecutor(max_workers=workers, initializer=quiet_worker)
        except OSError as exc:  # its semaphores live in /dev/shm: a full disk or ulimit -f stops it
            raise GemNavDataError(
                f"cannot start {workers} worker processes ({exc.strerror or exc}); free disk "
                "space or raise the file size limit (ulimit -f), or pass --workers 1",
                exit_status=EXIT_RUNTIME,
            ) from exc
        try:
            futures = {pool.submit(process_bag, j, i % workers): i for i, j in enumerate(jobs)}
            for f in as_completed(futures):
                i = futures[f]
                rows[i] = progress.done(f.result(), sizes[i])
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    return rows


def refuse_frame_stores(recordings: list[Path]) -> None:
    """A frame store (or a trajectory folder of one) is output, never a recording."""
    for p in recordings:
        real = p.resolve()
        for folder in (real, real.parent):
            if (folder / MARKER_DIR).is_dir() or (folder / fs.INDEX_FILE).is_file():
                raise GemNavDataError(
                    f"{p}: is {'a trajectory of ' if folder != real else ''}a GemNav frame store "
                    f"({folder}), not a recording; extracting it would duplicate its "
                    "trajectories: pass the original recordings"
                )


def expand_paths(paths: list[Path]) -> list[Path]:
    """Recordings named by PATHs: a recording as itself, a folder of recordings expanded."""
    out: list[Path] = []
    for p in paths:
        if p.is_file() or detect_container(p) is not None:
            out.append(p)
            continue
        kids = sorted(
            k
            for k in p.iterdir()
            if (k.is_file() and k.name.endswith(BAG_SUFFIXES) and k.suffix != ".db3")
            or (k.is_dir() and detect_container(k) is not None)
        )
        if not kids:
            raise GemNavDataError(
                f"{p}: folder holds no recordings (*.bag, *.bag.active, *.mcap, ROS2 bag folders, "
                "image folders with poses.csv/parquet)"
            )
        out.extend(kids)
    unique: dict[Path, Path] = {}
    for p in out:  # the same recording named twice is read once
        unique.setdefault(p.resolve(), p)
    return list(unique.values())


def _sources(paths: list[Path]) -> list[str]:
    cwd = Path.cwd()
    out = []
    for p in paths:
        if p.is_absolute() and p.is_relative_to(cwd):
            p = p.relative_to(cwd)
        out.append(str(p))
    return out


def _stem(p: Path) -> str:
    name = p.name
    for suf in BAG_SUFFIXES:
        if name.endswith(suf) and len(name) > len(suf):
            name = name[: -len(suf)]
            break
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "bag"


def _groups(paths: list[Path]) -> list[str]:
    """Bag stems, made unique with parent folder names where two bags share a stem."""
    groups = [_stem(p) for p in paths]
    for i, g in enumerate(groups):
        if groups.count(g) > 1:
            parents = [_stem(Path(x)) for x in paths[i].resolve().parent.parts[-2:]]
            groups[i] = "_".join([*parents, g])
    return groups


def settings_hash(profile: CorpusProfile) -> str:
    d = asdict(profile)
    d.pop("source_file", None)
    if not d["tf_parent"]:  # no tf source: the hash of stores made before tf existed
        del d["tf_parent"], d["tf_child"]
    d["extract_version"] = EXTRACT_VERSION
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def prepare_output(out: Path, corpus: str) -> Path:
    """Create FRAMES/<corpus>; refuse a folder holding anything but a frame store."""
    corpus_dir = out / corpus
    try:
        corpus_dir.mkdir(parents=True, exist_ok=True)
        probe = corpus_dir / f"{fs.TMP_PREFIX}probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise GemNavDataError(
            f"{corpus_dir}: cannot write the frame store here ({exc.strerror or exc}); "
            "choose another --out"
        ) from exc
    foreign = sorted(p.name for p in corpus_dir.iterdir() if not _is_ours(p))
    if foreign:
        raise GemNavDataError(
            f"{corpus_dir}: holds other data, not a GemNav frame store ({', '.join(foreign[:5])}"
            f"{' ...' if len(foreign) > 5 else ''}); choose an empty or new --out"
        )
    return corpus_dir


def _is_ours(p: Path) -> bool:
    if p.name in (fs.INDEX_FILE, fs.REPORT_FILE, MARKER_DIR, LOCK_FILE) or p.name.startswith(
        fs.TMP_PREFIX
    ):
        return True
    return p.is_dir() and (p / fs.POSES_FILE).is_file() and (p / fs.FRAMES_DIR).is_dir()


def process_bag(job: BagJob, slot: int = 0) -> dict[str, Any]:
    """Extract one recording; returns its report row. Never raises for a bad recording."""
    row: dict[str, Any] = {
        "source": job.source,
        "group": job.group,
        "status": "skipped",
        "reason": "",
    }
    marker = job.corpus_dir / MARKER_DIR / f"{job.group}.json"
    try:
        state = _check_marker(job, marker)
        if state is not None:
            return state
        _clear_group(job)
        with open_recording(job.path, job.profile) as rec:
            row.update(_extract(job, rec, slot))
        if row["segments"] == 0:
            d = row["dropped"]
            row["status"], row["reason"] = (
                "skipped",
                (
                    f"no frames kept: {row['images_read']} images, "
                    f"{row['poses_read']} poses read; dropped "
                    + ", ".join(f"{k} {v}" for k, v in d.items() if v)
                ),
            )
            return row
        row["status"] = "extracted"
        marker.parent.mkdir(exist_ok=True)
        index_rows = row.pop("_index")
        fs.write_json_atomic(
            {
                "source": job.source,
                "size": _size(job.path),
                "settings_hash": job.settings_hash,
                "report": row,
                "index": index_rows,
            },
            marker,
        )
    except GemNavDataError as exc:
        row["reason"] = str(exc)
    except OSError as exc:  # a write failed (full disk, ulimit -f): name the file and the cause
        row["reason"] = str(write_failure(exc.filename or job.corpus_dir, exc))
    except Exception as exc:  # one bad recording must not stop the others
        row["reason"] = f"{job.path}: unexpected {type(exc).__name__}: {exc}"
    finally:
        _clear_tmp(job, str(os.getpid()))
    row.pop("_index", None)
    return row


def _size(path: Path) -> int:
    return path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.iterdir())


def _check_marker(job: BagJob, marker: Path) -> dict[str, Any] | None:
    """The up-to-date (or refusal) report row for a completed bag, else None (extract it)."""
    if not marker.is_file():
        return None
    try:
        info = read_marker(marker)
    except GemNavDataError:
        marker.unlink()  # our own damaged marker: redo the bag, which rewrites it
        return None
    if job.overwrite:
        marker.unlink()  # from here on the bag counts as not extracted
        return None
    trajs = [r["traj_id"] for r in info["index"]]
    if not all((job.corpus_dir / t / fs.POSES_FILE).is_file() for t in trajs):
        marker.unlink()  # our own output was damaged: redo it
        return None
    same = (info["settings_hash"], info["source"], info["size"]) == (
        job.settings_hash,
        job.source,
        _size(job.path),
    )
    row = dict(info["report"])
    if same:
        row["status"] = "up_to_date"
        return row
    return {
        "source": job.source,
        "group": job.group,
        "status": "skipped",
        "reason": f"{job.path}: {job.group} was extracted before from {info['source']} with other "
        "settings or content; pass --overwrite to redo it",
    }


def _clear_group(job: BagJob) -> None:
    """Remove this bag's trajectories left by an interrupted or overwritten run (ours only)."""
    pattern = re.compile(re.escape(job.group) + r"_\d{3,}")
    for p in job.corpus_dir.iterdir():
        if pattern.fullmatch(p.name) and _is_ours(p):
            fs.remove_tree(p)
    _clear_tmp(job, r"\d+")


def _clear_tmp(job: BagJob, pid: str) -> None:
    """Remove this bag's spool and unfinished trajectory folders (of process ``pid``)."""
    g = re.escape(job.group)
    pattern = re.compile(rf"{re.escape(fs.TMP_PREFIX)}(spool-{g}|{g}_\d{{3,}})-{pid}")
    for p in job.corpus_dir.iterdir():
        if pattern.fullmatch(p.name):
            fs.remove_tree(p)


class _Pass:
    """What one pass keeps in memory: per-image metadata and the pose arrays."""

    def __init__(self) -> None:
        self.img_recv, self.img_stamp = array("q"), array("q")
        self.img_w, self.img_h, self.img_file = array("i"), array("i"), array("q")
        self.pose_recv, self.pose_stamp, self.pose = array("q"), array("q"), array("d")
        self.n_images = self.n_corrupt = self.n_raw = 0
        self.n_bad_images = self.n_bad_poses = 0
        self.first_problem = self.first_bad_message = ""
        self.tf: TfBuffer | None = None  # with a tf pose topic, in place of the pose arrays


def _read(rec: Recording, spool: Path, max_side_px: int) -> _Pass:
    st = _Pass()
    for msg in rec.iter_messages():
        if isinstance(msg, BadMsg):
            kind = "image" if msg.is_image else "pose"
            st.n_bad_images += msg.is_image
            st.n_bad_poses += not msg.is_image
            st.first_bad_message = (
                st.first_bad_message or f"{kind} message at {msg.recv_ns} ns: {msg.problem}"
            )
            continue
        if isinstance(msg, TfMsg):
            st.tf = st.tf or TfBuffer()
            st.tf.add(msg)
            continue
        if not isinstance(msg, ImageMsg):
            st.pose_recv.append(msg.recv_ns)
            st.pose_stamp.append(msg.stamp_ns)
            st.pose.extend(msg[2:])
            continue
        st.n_images += 1
        try:
            if msg.raw is not None:
                r = msg.raw
                data: Any = encode_raw(r.data, r.width, r.height, r.encoding, r.step)
                st.n_raw += 1
            else:
                data = msg.jpeg
            if len(data) > MAX_IMAGE_BYTES:
                raise JpegError(f"{len(data)} bytes, over the {MAX_IMAGE_BYTES}-byte bound")
            info = jpeg_info(data, max_side_px)
        except JpegError as exc:
            st.n_corrupt += 1
            st.first_problem = st.first_problem or f"image at {msg.recv_ns} ns: {exc}"
            continue
        k = len(st.img_file)
        _spool_write(f"{spool}/{k:08d}.jpg", data)
        st.img_recv.append(msg.recv_ns)
        st.img_stamp.append(msg.stamp_ns)
        st.img_w.append(info.width)
        st.img_h.append(info.height)
        st.img_file.append(k)
    return st


def _spool_write(path: str, data: Any) -> None:
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
        finally:
            os.close(fd)
    except OSError as exc:
        raise write_failure(path, exc) from exc


def _extract(job: BagJob, rec: Recording, slot: int) -> dict[str, Any]:
    prof, sel = job.profile, rec.selection
    spool = job.corpus_dir / f"{SPOOL_PREFIX}{job.group}-{os.getpid()}"
    spool.mkdir()
    # progress: one line per recording as it finishes (run_jobs)
    st = _read(rec, spool, prof.max_image_side_px)
    gap_ns = round(prof.sync_max_gap_s * 1e9)
    img_stamp = np.frombuffer(st.img_stamp, np.int64)
    img_recv = np.frombuffer(st.img_recv, np.int64)
    tf_chain = ""
    if sel.pose_msgtype in TF_TYPES:  # poses from /tf: see gemnav_data.tf
        ts = sync_tf(st.tf or TfBuffer(), prof.tf_parent, prof.tf_child, img_stamp, img_recv,
                     gap_ns, str(job.path))
        img_t, stamp_source, img_fb, pose_fb = (
            ts.image_t, ts.stamp_source, ts.image_fallback, ts.pose_fallback)
        si = Sorted(ts.order, ts.n_image_duplicates, ts.n_image_out_of_order)
        sp = Sorted(np.zeros(0, np.int64), ts.link_duplicates, ts.link_out_of_order)
        interp, n_poses, tf_chain = ts.interp, ts.n_link_samples, ts.chain
    else:
        # Either stream without header stamps: receive time for both (never a mix of clocks).
        img_t, pose_t, stamp_source, img_fb, pose_fb = choose_stamps_pair(
            img_stamp, img_recv,
            np.frombuffer(st.pose_stamp, np.int64), np.frombuffer(st.pose_recv, np.int64),
        )
        pose = np.frombuffer(st.pose, np.float64).reshape(-1, 7)
        si, sp = sort_dedupe(img_t), sort_dedupe(pose_t)
        interp = interpolate(
            img_t[si.order], pose_t[sp.order], pose[sp.order, :3], pose[sp.order, 3:], gap_ns
        )
        n_poses = len(pose)
    frames = si.order
    frames = frames[interp.ok]
    # Cut at time gaps before any arithmetic over the span (a 1970 -> 2023 clock jump).
    keep = decimate(img_t[frames], prof.rate_hz, round(prof.max_time_gap_s * 1e9))
    frames, xyz, quat = frames[keep], interp.xyz_m[keep], interp.quat_xyzw[keep]
    cfg = SegmentConfig(prof.max_time_gap_s, prof.max_speed_mps, prof.min_frames)
    seg = segment(img_t[frames], xyz, quat, cfg)

    settings = {
        "corpus": job.corpus,
        "profile": prof.name,
        "image_topic": sel.image_topic,
        "image_msgtype": sel.image_msgtype,
        "pose_topic": sel.pose_topic,
        "pose_msgtype": sel.pose_msgtype,
        "stamp_source": stamp_source,
        "raw_encoded": st.n_raw > 0,
        "sync_max_gap_s": prof.sync_max_gap_s,
        "max_time_gap_s": prof.max_time_gap_s,
        "max_speed_mps": prof.max_speed_mps,
        "min_frames": prof.min_frames,
        "sigma_frames": prof.sigma_frames,
        "val_only": prof.val_only,
        "settings_hash": job.settings_hash,
        "extract_version": EXTRACT_VERSION,
    }
    index_rows = []
    widths, heights = np.frombuffer(st.img_w, np.int32), np.frombuffer(st.img_h, np.int32)
    files = np.frombuffer(st.img_file, np.int64)
    for k, idx in enumerate(seg.segments):
        traj_id = f"{job.group}_{k:03d}"
        f = frames[idx]
        t, p, q = img_t[f], xyz[idx], quat_normalize(quat[idx])
        _write_trajectory(job.corpus_dir, traj_id, spool, files[f], t, p, q, widths[f], heights[f])
        index_rows.append(
            {
                "traj_id": traj_id,
                "source": job.source,
                "source_group": job.group,
                "robot": sel.robot,
                "n_frames": len(idx),
                "duration_s": float(t[-1] - t[0]) / 1e9,
                "path_length_m": path_length_m(p),
                "rate_hz": float(prof.rate_hz),
                "mean_rate_hz": (len(idx) - 1) / (float(t[-1] - t[0]) / 1e9),
                "first_stamp_ns": int(t[0]),
                "last_stamp_ns": int(t[-1]),
                **settings,
            }
        )
    n_synced = int(interp.ok.sum())
    return {
        "robot": sel.robot,
        "image_topic": sel.image_topic,
        "pose_topic": sel.pose_topic,
        "image_msgtype": sel.image_msgtype,
        "pose_msgtype": sel.pose_msgtype,
        "stamp_source": stamp_source,
        "images_read": st.n_images,
        "poses_read": n_poses,
        **({"tf_chain": tf_chain} if tf_chain else {}),
        "raw_encoded": st.n_raw,
        "frames_kept": int(sum(len(s) for s in seg.segments)),
        "segments": len(seg.segments),
        "bad_pose_messages": st.n_bad_poses,
        "first_bad_message": st.first_bad_message,
        "dropped": {
            "bad_message": st.n_bad_images,
            "duplicate_stamp": si.n_duplicates,
            "corrupt_jpeg": st.n_corrupt,
            "no_pose_within_bound": len(si.order) - n_synced,
            "decimated": int((~keep).sum()),
            "nonfinite_pose": seg.n_nonfinite,
            "short_segment": seg.n_short_frames,
        },
        "first_corrupt": st.first_problem,
        "cuts": {
            "time_gap": seg.cuts_time_gap,
            "pose_jump": seg.cuts_pose_jump,
            "nonfinite": seg.cuts_nonfinite,
            "short_segments_dropped": seg.n_short_segments,
        },
        "stamp_fallback": {"images": img_fb, "poses": pose_fb},
        "out_of_order": {"images": si.n_out_of_order, "poses": sp.n_out_of_order},
        "duplicate_pose_stamps": sp.n_duplicates,
        "_index": index_rows,
    }


def _write_trajectory(
    corpus_dir: Path,
    traj_id: str,
    spool: Path,
    files: np.ndarray,
    t: np.ndarray,
    xyz: np.ndarray,
    quat: np.ndarray,
    w: np.ndarray,
    h: np.ndarray,
) -> None:
    tmp = corpus_dir / f"{fs.TMP_PREFIX}{traj_id}-{os.getpid()}"
    (tmp / fs.FRAMES_DIR).mkdir(parents=True)
    for j, k in enumerate(files.tolist()):  # str paths: pathlib costs more than the rename
        os.rename(f"{spool}/{k:08d}.jpg", f"{tmp}/{fs.frame_name(j)}")
    rpy = np.stack(quat_to_rpy(quat), axis=-1)
    fs.write_table_atomic(fs.poses_table(t, xyz, quat, rpy, w, h), tmp / fs.POSES_FILE)
    os.rename(tmp, corpus_dir / traj_id)


def write_index(corpus_dir: Path) -> int:
    """Index of every completed bag in the store; written only if its bytes change."""
    rows: list[dict[str, Any]] = []
    for m in sorted((corpus_dir / MARKER_DIR).glob("*.json")):
        rows.extend(read_marker(m)["index"])
    if not rows:
        return 0
    rows.sort(key=lambda r: r["traj_id"])
    table = pa.Table.from_pylist(rows, schema=INDEX_SCHEMA)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    _write_bytes_if_changed(buf.getvalue(), corpus_dir / fs.INDEX_FILE)
    return len(rows)


_MARKER_KEYS: dict[str, type] = {
    "source": str, "size": int, "settings_hash": str, "report": dict, "index": list,
}
_INDEX_TYPES: dict[pa.DataType, type | tuple[type, ...]] = {
    pa.string(): str, pa.int32(): int, pa.int64(): int, pa.float64(): (int, float),
    pa.bool_(): bool,
}


def read_marker(path: Path) -> dict[str, Any]:
    """A completion marker, schema-checked; a GemNavDataError in one line if it is damaged."""

    def damaged(why: str) -> GemNavDataError:
        return GemNavDataError(
            f"{path}: damaged completion marker ({why}); delete it and rerun extract on that "
            "recording",
            exit_status=EXIT_RUNTIME,
        )

    try:
        info = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError included
        raise damaged(f"not JSON: {exc}") from None
    if not isinstance(info, dict):
        raise damaged(f"a JSON {type(info).__name__}, not an object")
    for key, typ in _MARKER_KEYS.items():
        if not isinstance(info.get(key), typ) or isinstance(info.get(key), bool):
            raise damaged(f"key {key!r} missing or not a {typ.__name__}")
    for i, row in enumerate(info["index"]):
        if not isinstance(row, dict):
            raise damaged(f"index[{i}] is not an object")
        for f in INDEX_SCHEMA:
            v, want = row.get(f.name), _INDEX_TYPES[f.type]
            if not isinstance(v, want) or (isinstance(v, bool) and f.type != pa.bool_()):
                raise damaged(f"index[{i}] column {f.name!r} is {v!r}, not of type {f.type}")
    return info


def _write_bytes_if_changed(data: bytes, path: Path) -> None:
    if path.is_file() and path.read_bytes() == data:
        return
    fs.write_atomic(path, lambda tmp: tmp.write_bytes(data))


# What the report table's columns mean: printed under the table and in ``--help``.
TABLE_LEGEND = (
    "columns: stamps = time source (header, or receive when header stamps are zero); "
    "kept = frames written; frames dropped: dup = duplicate stamp, badjpg = corrupt JPEG, "
    "nopose = no pose within sync_max_gap_s, decim = thinned to the profile's rate_hz, "
    "nan = non-finite pose, short = in a segment below min_frames; "
    "segs = trajectories written"
)


def format_report(rows: list[dict[str, Any]]) -> str:
    """The report as a fixed-width table, one line per recording, reasons below."""
    short = {
        "bad_message": "badmsg",
        "duplicate_stamp": "dup",
        "corrupt_jpeg": "badjpg",
        "no_pose_within_bound": "nopose",
        "decimated": "decim",
        "nonfinite_pose": "nan",
        "short_segment": "short",
    }
    head = ["recording", "status", "robot", "stamps", "kept",
            *(v for k, v in short.items() if k != "bad_message"), "badmsg", "segs"]
    lines = []
    for r in rows:
        d = r.get("dropped", {})
        lines.append(
            [
                r["group"][:32],
                r["status"],
                r.get("robot", "-"),
                r.get("stamp_source", "-"),
                str(r.get("frames_kept", "-")),
                *(str(d.get(k, "-")) for k in short if k != "bad_message"),
                _bad_messages(r),
                str(r.get("segments", "-")),
            ]
        )
    widths = [max(len(x) for x in col) for col in zip(head, *lines, strict=True)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*ln) for ln in lines]
    out += textwrap.wrap(TABLE_LEGEND, 100)
    notes = [f"  {r['group']}: {r['reason']}" for r in rows if r.get("reason")]
    notes += [
        f"  {r['group']}: undecodable messages dropped (first: {r['first_bad_message']})"
        for r in rows
        if r.get("first_bad_message")
    ]
    notes += [
        f"  {r['group']}: {r['stamp_fallback']} messages had no header stamp; receive time "
        "used for both streams"
        for r in rows
        if r.get("stamp_source") == "receive"
    ]
    return "\n".join(out + (["notes:", *notes] if notes else []))


def _bad_messages(row: dict[str, Any]) -> str:
    """Image + pose messages dropped because their bytes did not decode."""
    if "dropped" not in row:
        return "-"
    return str(row["dropped"].get("bad_message", 0) + row.get("bad_pose_messages", 0))
