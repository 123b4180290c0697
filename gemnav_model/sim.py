"""``gemnav-sim``: closed-loop evaluation in the synthetic world (does a policy reach the goal?).

    gemnav-sim episodes --seed S --n N --out E.parquet
    gemnav-sim run --episodes E.parquet --policy adapter --adapter RUN [--model DIR]
                   [--history h] [--decode continuous|snapped] --out DIR [--plot]
    gemnav-sim run --episodes E.parquet --policy oracle|straight|random --out DIR
    gemnav-sim compare --out TABLE.md LABEL=SIMDIR[,EVALDIR] ...

The simulator core (world, robot, controller, episodes, outcomes, baselines) is numpy-only in
``gemnav_data.synthetic``; this module adds the adapter policy (``Policy.step`` on the rendered
frames, JPEG-encoded as the synthetic corpus stores them, so preprocessing is training's) and
the command line. The adapter is loaded, and refused if it was trained on another base model,
before any episode runs.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from gemnav_data.errors import GemNavDataError
from gemnav_data.synthetic.baselines import BASELINES, make_baseline
from gemnav_data.synthetic.closedloop import Action, Observation, SimConfig, SimPolicy, run_episode
from gemnav_data.synthetic.episodes import (
    EpisodeConfig,
    encode_jpeg,
    make_episodes,
    read_episodes,
    records,
    write_episodes,
)
from gemnav_data.synthetic.outcomes import HEADER, MODALITY_NAMES, table_rows
from gemnav_data.synthetic.simout import (
    PATHS_PNG,
    check_out_dir,
    plot_paths,
    read_summary,
    write_results,
    write_video,
)

N_VIDEOS = 3


class AdapterPolicy:
    """A loaded ``Policy`` in the simulator: frames in as JPEG bytes, its output as an Action."""

    needs_images = True

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.history = int(policy.history)
        self._goal: bytes | None = None

    def reset(self, episode: dict[str, Any]) -> None:
        self._goal = None

    def act(self, obs: Observation) -> Action:
        assert obs.current is not None
        if obs.goal_image is not None and self._goal is None:
            self._goal = encode_jpeg(obs.goal_image)
        with warnings.catch_warnings():
            # A goal beyond 15 m is clamped (reported per step); transformers deprecation notes.
            warnings.simplefilter("ignore")
            out = self.policy.step(
                encode_jpeg(obs.current),
                goal_image=self._goal if obs.goal_image is not None else None,
                goal_xy=obs.goal_xy_m,
                history=[encode_jpeg(h) for h in obs.history],
            )
        return Action(out.kind, out.waypoints_m, out.raw_text)


def _episodes(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise GemNavDataError(f"--out {out} exists; pass --overwrite to replace it")
    cfg = EpisodeConfig(seed=args.seed, n=args.n, d_min_m=args.d_min, d_max_m=args.d_max,
                        out_of_view_frac=args.out_of_view, profile=args.profile,
                        width=args.width, height=args.height)
    cfg.validate()
    t0 = time.perf_counter()
    df, meta = make_episodes(cfg)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_episodes(df, meta, out)
    counts = ", ".join(f"{MODALITY_NAMES[m]} {int((df['modality'] == m).sum())}"
                       for m in sorted(int(v) for v in df["modality"].unique()))
    print(f"gemnav-sim episodes: {len(df)} episodes in world seed {meta['world_seed']} "
          f"(world version {meta['world_version']}, fingerprint {meta['world_fingerprint']}): "
          f"{counts}; goal out of view at start: {int((~df['goal_in_view']).sum())}; "
          f"d {df['goal_dist_m'].min():.1f}-{df['goal_dist_m'].max():.1f} m -> {out} "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0


def _load_policy(args: argparse.Namespace, world: Any,
                 seed: int) -> tuple[SimPolicy, dict[str, Any]]:
    if args.policy != "adapter":
        if args.adapter or args.model:
            raise GemNavDataError(f"--policy {args.policy} takes no --adapter/--model")
        return make_baseline(args.policy, world, seed), {"policy": args.policy}
    if not args.adapter:
        raise GemNavDataError("--policy adapter needs --adapter RUN_DIR (a gemnav-train run)")
    from gemnav_model.policy import Policy

    policy = Policy.load(args.model, args.adapter, device=args.device, history=args.history,
                         decode=args.decode, compile=False)
    info = {"policy": "adapter", "adapter": str(args.adapter), "model": str(args.model or ""),
            "history": policy.history, "trained_history": policy.trained_history,
            "decode": args.decode}
    return AdapterPolicy(policy), info


def _run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    check_out_dir(out, args.overwrite)
    episodes, meta, world = read_episodes(args.episodes)
    if args.seed is not None and args.seed != meta["seed"]:
        raise GemNavDataError(f"{args.episodes}: episodes of seed {meta['seed']}, --seed "
                              f"{args.seed} expected; pass the episode file of seed {args.seed}")
    ep_cfg = EpisodeConfig(**meta["config"])
    sim = SimConfig(policy_hz=args.policy_hz, time_limit_s=args.time_limit_s,
                    history_spacing_s=args.history_spacing_s)
    sim.validate()
    if args.limit:
        episodes = episodes.head(args.limit)
    policy, info = _load_policy(args, world, meta["seed"])  # refuses a mismatched adapter here
    label = args.label or _label(info)
    rows, paths, videos = [], [], []
    t0 = time.perf_counter()
    for k, ep in enumerate(records(episodes)):
        res = run_episode(world, ep_cfg, ep, policy, sim, record=args.plot and k < N_VIDEOS)
        rows.append(res.row)
        paths.append(res.path_xy)
        videos.append(res.frames)
        r = res.row
        print(f"  episode {r['episode']:3d} {MODALITY_NAMES[r['modality']]:8s} {r['outcome']:7s} "
              f"({r['end_reason']}, {r['time_s']:.1f} s, d {r['path_length_m']:.1f} m, final "
              f"{r['final_dist_m']:.2f} m, nearest {r['nearest_dist_m']:.2f} m, invalid "
              f"{r['n_invalid']}/{r['n_queries']})", flush=True)
    info.update(episodes=str(args.episodes), seed=meta["seed"], world_seed=meta["world_seed"],
                world_fingerprint=meta["world_fingerprint"], world_version=meta["world_version"],
                policy_hz=sim.policy_hz, time_limit_s=sim.time_limit_s,
                history_spacing_s=sim.history_spacing_s, robot=vars(sim.robot),
                wall_s=round(time.perf_counter() - t0, 1))
    summary = write_results(out, rows, paths, info, label)
    if args.plot:
        plot_paths(out / PATHS_PNG, world, episodes, pd.DataFrame(rows), paths,
                   f"{label}: {len(rows)} episodes, seed {meta['seed']} "
                   "(green stop, orange partial, red miss)")
        for k, frames in enumerate(videos):
            if frames:
                write_video(out / f"episode_{rows[k]['episode']:03d}.mp4", frames, sim.policy_hz)
    print("\n".join([HEADER, "|" + "---|" * 9, *table_rows(summary, label)]))
    print(f"gemnav-sim run: {len(rows)} episodes -> {out}")
    return 0


def _label(info: dict[str, Any]) -> str:
    if info["policy"] != "adapter":
        return str(info["policy"])
    name = Path(info["adapter"]).name
    window = "" if info["history"] == info["trained_history"] else f", window {info['history']}"
    return f"{name} (h={info['trained_history']}{window}, {info['decode']})"


def _offline(eval_dir: Path) -> tuple[str, str]:
    """Combined ADE / FDE (continuous decode, first set) of a gemnav-eval folder."""
    import json

    path = eval_dir / "metrics.json"
    try:
        sets = json.loads(path.read_text())["sets"]
    except (OSError, ValueError, KeyError) as exc:
        raise GemNavDataError(f"{path}: not a gemnav-eval metrics.json ({exc})") from exc
    name = "ood" if "ood" in sets else next(iter(sets))
    g = sets[name]["decode"].get("continuous") or next(iter(sets[name]["decode"].values()))
    c = g["combined"]

    def f(v: Any) -> str:
        return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.2f}"

    return f(c.get("ade_m")), f(c.get("fde_m"))


def _compare(args: argparse.Namespace) -> int:
    lines = ["| Policy | offline ADE (m) | offline FDE (m) | SR stop/partial/miss | stop rate | "
             "pose-goal SR | t (s) | d (m) | Δ final (nearest) (m) | SPL | collisions | "
             "invalid outputs |", "|" + "---|" * 12]
    for spec in args.rows:
        label, _, dirs = spec.partition("=")
        sim_dir, _, eval_dir = dirs.partition(",")
        if not label or not sim_dir:
            raise GemNavDataError(f"compare: {spec!r}: write LABEL=SIMDIR[,EVALDIR]")
        s = read_summary(Path(sim_dir))
        ade, fde = _offline(Path(eval_dir)) if eval_dir else ("-", "-")
        g, pose = s["overall"], s["modality"].get("4")
        pose_sr = f"{pose['stop']}/{pose['partial']}/{pose['miss']}" if pose else "-"
        lines.append(
            f"| {label} | {ade} | {fde} | {g['stop']}/{g['partial']}/{g['miss']} | "
            f"{g['stop_rate']:.2f} | {pose_sr} | {g['time_s']['mean']:.1f} | "
            f"{g['path_length_m']['mean']:.2f} | {g['final_dist_m']['mean']:.2f} "
            f"({g['nearest_dist_m']['mean']:.2f}) | {g['spl']:.2f} | {g['collisions']} | "
            f"{g['invalid_outputs']}/{g['queries']} |")
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out:
        from gemnav_data.framestore import write_atomic

        write_atomic(Path(args.out), lambda tmp: tmp.write_text(text))
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gemnav-sim", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    e = sub.add_parser("episodes", help="seeded start/goal episodes in the procedural world")
    e.add_argument("--seed", type=int, required=True)
    e.add_argument("--n", type=int, default=30, help="number of episodes (default 30)")
    e.add_argument("--out", required=True, type=Path, help="episode file (.parquet)")
    e.add_argument("--d-min", type=float, default=2.0, help="goal distance low (m, default 2)")
    e.add_argument("--d-max", type=float, default=14.0, help="goal distance high (m, default 14)")
    e.add_argument("--out-of-view", type=float, default=0.3,
                   help="share of episodes starting with the goal out of view (default 0.3)")
    e.add_argument("--profile", default="scand-spot",
                   help="camera and look of this synth profile (default scand-spot)")
    e.add_argument("--width", type=int, default=96, help="image width (default 96, as synth)")
    e.add_argument("--height", type=int, default=54, help="image height (default 54)")
    e.add_argument("--overwrite", action="store_true")
    r = sub.add_parser("run", help="drive a policy through every episode of a file")
    r.add_argument("--episodes", required=True, type=Path)
    r.add_argument("--policy", required=True, choices=("adapter", *BASELINES))
    r.add_argument("--adapter", type=Path, help="gemnav-train run folder (--policy adapter)")
    r.add_argument("--model", type=Path, help="base model folder (default: the adapter's)")
    r.add_argument("--history", type=int, help="history window (default: the adapter's h)")
    r.add_argument("--decode", choices=("continuous", "snapped"), default="continuous")
    r.add_argument("--out", required=True, type=Path)
    r.add_argument("--seed", type=int, help="refuse an episode file of another seed")
    r.add_argument("--policy-hz", type=float, default=2.0, help="query rate (default 2 Hz)")
    r.add_argument("--time-limit-s", type=float, default=60.0, help="per episode (default 60)")
    r.add_argument("--history-spacing-s", type=float, default=0.05,
                   help="time between history frames (default 0.05 s: SCAND stride 1 at 20 Hz)")
    r.add_argument("--limit", type=int, help="only the first N episodes")
    r.add_argument("--label", help="the policy's name in tables")
    r.add_argument("--device", default="cpu")
    r.add_argument("--plot", action="store_true", help=f"paths.png and {N_VIDEOS} camera MP4s")
    r.add_argument("--overwrite", action="store_true", help="replace results in --out")
    c = sub.add_parser("compare", help="offline ADE beside closed-loop outcomes, one table")
    c.add_argument("rows", nargs="+", metavar="LABEL=SIMDIR[,EVALDIR]")
    c.add_argument("--out", type=Path, help="also write the table here (markdown)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return {"episodes": _episodes, "run": _run, "compare": _compare}[args.command](args)
    except GemNavDataError as exc:
        print(f"gemnav-sim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gemnav-sim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
