"""The closed-loop simulator's own cost per control step against a tiny-model policy step (CPU).

    python bench/bench_sim.py [--size 224] [--queries 40] [--model DIR]

A control step here is one policy query cycle: at the default 2 Hz that is one render of the
current view (plus h history frames), their JPEG encoding (what the adapter glue hands
``Policy.step``), and 10 control ticks of pure pursuit + unicycle + collision check + the
episode's bookkeeping. It is measured end to end through ``closedloop.run_episode`` with a
policy that does everything the adapter glue does except calling the model, and broken down by
part. The policy step is ``Policy.step`` of the untrained tiny Gemma 4 (``make-tiny``, which
generates the full 18 tokens of a trajectory answer) on the same JPEGs, median over the
queries after a warm-up. Target: the simulator below 10% of the policy step.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gemnav_data.synthetic.baselines import OraclePolicy
from gemnav_data.synthetic.closedloop import Action, Observation, SimConfig, run_episode
from gemnav_data.synthetic.episodes import (
    EpisodeConfig,
    build_world,
    encode_jpeg,
    make_episodes,
    records,
)
from gemnav_data.synthetic.robot import PurePursuit, RobotConfig, Unicycle


class _NoModel:
    """Everything the adapter glue does (JPEG-encode the views, the goal once per episode)
    except calling the model; the oracle's waypoints drive, so the robot crosses the field."""

    needs_images = True

    def __init__(self, oracle: OraclePolicy, history: int) -> None:
        self.oracle, self.history = oracle, history
        self.encoded: list[tuple[bytes, list[bytes], bytes]] = []
        self.goal = b""

    def reset(self, episode: dict[str, Any]) -> None:
        self.goal = b""  # the oracle was planned before the clock started

    def act(self, obs: Observation) -> Action:
        assert obs.current is not None
        if obs.goal_image is not None and not self.goal:
            self.goal = encode_jpeg(obs.goal_image)
        self.encoded.append((encode_jpeg(obs.current), [encode_jpeg(h) for h in obs.history],
                             self.goal))
        return self.oracle.act(obs)


def _ms(fn: Any, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return 1000 * (time.perf_counter() - t0) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=224, help="square render size (224)")
    parser.add_argument("--queries", type=int, default=40, help="queries per measurement")
    parser.add_argument("--model", type=Path, help="a tiny model folder (default: make one)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    warnings.simplefilter("ignore")
    import torch

    torch.set_num_threads(1)
    from gemnav_model.policy import Policy
    from gemnav_model.tiny import make_tiny

    ep_cfg = EpisodeConfig(seed=0, n=4, width=args.size, height=args.size)
    episodes, _ = make_episodes(ep_cfg)
    world = build_world(0, ep_cfg.profile)
    sim = SimConfig(policy_hz=2.0)
    with tempfile.TemporaryDirectory() as tmp:
        model = args.model or make_tiny(Path(tmp) / "tiny", seed=0)
        policy = Policy.load(model, compile=False)
        rows = []
        for h in (0, 2):
            oracle = OraclePolicy(world)
            nm = _NoModel(oracle, h)
            spent, queries = 0.0, 0
            for ep in records(episodes):
                oracle.reset(ep)
                t0 = time.perf_counter()
                res = run_episode(world, ep_cfg, ep, nm, sim)
                spent += time.perf_counter() - t0
                queries += res.row["n_queries"]
            loop_ms = 1000 * spent / queries
            pose = np.array([1.0, 2.0, 0.3])
            render = _ms(lambda pose=pose: world.render(*pose, args.size, args.size,
                                                        ep_cfg.hfov_deg),
                         20)
            img = world.render(*pose, args.size, args.size, ep_cfg.hfov_deg)
            enc = _ms(lambda img=img: encode_jpeg(img), 50)
            robot, ctrl = Unicycle(pose, RobotConfig()), PurePursuit(RobotConfig())
            ctrl.set_path(np.stack([np.linspace(1, 4, 9), np.linspace(2, 2.5, 9)], axis=-1))

            def ticks(robot: Unicycle = robot, ctrl: PurePursuit = ctrl) -> None:
                for _ in range(sim.query_every):
                    robot.step(*ctrl.command(robot.pose, robot.speed_mps))
                    world.clearance_m(robot.pose[None, :2])

            tick = _ms(ticks, 20)
            steps = []
            for k, (cur, hist, goal) in enumerate(nm.encoded[:args.queries]):
                p = policy.variant(optimized=True, compile=False, history=h)
                t = time.perf_counter()
                # Modality 5 (goal image + coordinate) for every step: the costliest prompt.
                p.step(cur, goal_image=goal or cur, goal_xy=(4.0, 1.0), history=hist)
                if k >= 3:  # warm-up
                    steps.append(1000 * (time.perf_counter() - t))
            pol_ms = float(np.median(steps))
            rows.append((h, render * (1 + h), enc * (2 + h), tick, loop_ms, pol_ms))
    print(f"closed-loop step cost, {args.size}x{args.size} frames, 2 Hz queries over "
          f"{len(episodes)} oracle-driven episodes "
          f"({sim.query_every} control ticks each), one thread, ms per query")
    print("| h | render (1+h frames) | JPEG encode (cur+hist+goal) | controller+robot+collision "
          "x10 | sim loop end to end (incl. encode) | tiny policy step (median) | sim / policy |")
    print("|---|---|---|---|---|---|---|")
    for h, r, e, t, loop, pol in rows:
        print(f"| {h} | {r:.2f} | {e:.2f} | {t:.2f} | {loop:.2f} | {pol:.1f} | "
              f"{loop / pol:.1%} |")


if __name__ == "__main__":
    main()
