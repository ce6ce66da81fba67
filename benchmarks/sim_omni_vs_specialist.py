"""The paper's first question in simulation: does one omni-modal policy match single-modality specialists?

OmniVLA (paper, Tables II and III) compares the omni-modal model with models trained on one goal
modality each. Here, with the same simulated demonstrations and the same step budget:

1. `omnivla-sim-record` writes expert demonstrations (seeds 0 .. N-1; every frame has pose, image and
   language goals);
2. `lerobot-train` trains OmniVLA-edge (small preset) five times: `omni` with modality dropout over
   every available modality, and one specialist per test modality, restricted with
   `--policy.modality_weights='{"<modality>": 1.0}'` (draccus parses the JSON into the dict field);
3. `lerobot-eval --env.type=omnivla_miniworld` evaluates each on held-out seeds (--eval-seed, default
   1000): the omni policy on every test modality, each specialist on its own;
4. the table of success rate and progress per test modality is printed and written as JSON, with the
   scripted expert on the same seeds as the reference (what the env allows).

    python benchmarks/sim_omni_vs_specialist.py --out outputs/sim_bench           # < 1 h on 2 CPU cores
    python benchmarks/sim_omni_vs_specialist.py --out outputs/sim_bench_quick --quick   # ~8 min

`--quick` proves the pipeline, not the question: 6 episodes of short drives, 10 training steps, 2
evaluation episodes per modality.

The CLIP text tower is a tiny random one (`write_tiny_clip`, no Hub access needed): instructions are
still told apart by their (fixed, random) embeddings. Stages whose output exists are reused, so an
interrupted run continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from lerobot_omnivla.demo.steps import console_script as _bin
from lerobot_omnivla.demo.steps import run_logged as _run
from lerobot_omnivla.demo.steps import sim_eval_command

TEST_MODALITIES = ("pose", "image", "language", "language+pose")
# Full run on the 2-core box, sized to fit an hour: record ~1.5 min, 5 x 400 training steps (~0.85 s per
# step at batch 16: 6 context frames + the goal through the small preset, forward and backward; measured
# on a 600-step run) ~29 min, 160 evaluation episodes ~10 min (~47 closed-loop steps/s in lerobot-eval).
FULL = {"episodes": 60, "steps": 400, "batch_size": 16, "eval_episodes": 20, "max_steps": 150, "image_size": 64}
LEARNING_RATE = 1e-3  # the demo recipe's: at the default 1e-4 a few hundred steps barely move the small preset
# Quick: short drives (1-1.8 m, 2.2-3 m for language+pose) that the expert finishes within max_steps.
QUICK = {"episodes": 6, "steps": 10, "batch_size": 8, "eval_episodes": 2, "max_steps": 60, "image_size": 64}
QUICK_DISTANCES = {"goal_distance": (1.0, 1.8), "via_goal_distance": (2.2, 3.0)}


def policies() -> dict[str, list[str]]:
    """Name -> extra lerobot-train flags: the omni model and one specialist per test modality."""
    out = {"omni": []}
    for m in TEST_MODALITIES:
        out[f"specialist_{m}"] = [f"--policy.modality_weights={json.dumps({m: 1.0})}"]
    return out


def expert_reference(modalities, seeds, image_size, max_steps, distances: dict | None = None) -> dict:
    """Success rate (%) and mean final progress of the scripted expert on the evaluation seeds."""
    from lerobot_omnivla.envs.miniworld_nav import MiniWorldNavEnv
    from lerobot_omnivla.sim.expert import ScriptedExpert
    from lerobot_omnivla.sim.world import WorldConfig

    world = WorldConfig(start_goal_distance=distances["goal_distance"],
                        via_goal_distance=distances["via_goal_distance"]) if distances else WorldConfig()
    out = {}
    for m in modalities:
        env = MiniWorldNavEnv(m, image_size=(image_size, image_size), world=world)
        wins, progress = 0, 0.0
        try:
            for s in seeds:
                env.reset(seed=s)
                expert = ScriptedExpert(env.nav_task, env.spacing_m)
                info = {"is_success": False, "progress": 0.0}
                for _ in range(max_steps):
                    _, _, done, _, info = env.step(expert.plan(env.pose))
                    if done:
                        break
                wins += info["is_success"]
                progress += info["progress"]
        finally:
            env.close()
        out[m] = {"success": 100.0 * wins / len(seeds), "progress": progress / len(seeds)}
    return out


def env_steps_per_second(image_size: int, steps: int = 300) -> float:
    """`omnivla_miniworld` steps per second (controller, dynamics, collision checks, one render)."""
    import numpy as np

    from lerobot_omnivla.envs.miniworld_nav import MiniWorldNavEnv

    env = MiniWorldNavEnv("pose", image_size=(image_size, image_size))
    try:
        env.reset(seed=0)
        plan = np.tile([0.5, 0.1, 1.0, 0.0], 8).astype(np.float32)  # a gentle left arc
        start = time.perf_counter()
        for k in range(steps):
            if env.step(plan)[2]:
                env.reset(seed=k)
        return steps / (time.perf_counter() - start)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/sim_omni_vs_specialist"))
    parser.add_argument("--quick", action="store_true", help="a few minutes: tiny data, 10 steps, 2 episodes")
    for key, value in FULL.items():
        parser.add_argument(f"--{key.replace('_', '-')}", type=int, default=None, help=f"(full run: {value})")
    parser.add_argument("--seed", type=int, default=0, help="first recording seed")
    parser.add_argument("--eval-seed", type=int, default=1000, help="first evaluation seed (held out)")
    args = parser.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    for key in FULL:
        if getattr(args, key) is not None:
            cfg[key] = getattr(args, key)
    if args.eval_seed < args.seed + cfg["episodes"]:
        raise SystemExit("--eval-seed must lie beyond the recording seeds (held-out rooms)")

    start = time.perf_counter()
    out = args.out.resolve()
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    size = cfg["image_size"]
    distances = QUICK_DISTANCES if args.quick else None
    record_flags, env_flags = [], []
    if distances:
        for key, (lo, hi) in distances.items():
            record_flags += [f"--{key.replace('_', '-')}", str(lo), str(hi)]
            env_flags.append(f"--env.{key}=[{lo},{hi}]")

    data = out / "data"
    if not (data / "meta" / "info.json").is_file():
        timings["record_s"] = _run([_bin("omnivla-sim-record"), "--root", str(data), "--episodes", str(cfg["episodes"]),
                                    "--seed", str(args.seed), "--image-size", f"{size}x{size}", "--no-progress",
                                    "--overwrite", *record_flags], logs / "record.log")
    from lerobot_omnivla.policy.edge.text_encoder import write_tiny_clip

    clip = out / "text_encoder"
    if not (clip / "config.json").is_file():
        write_tiny_clip(clip)

    results: dict[str, dict] = {}
    for name, extra in policies().items():
        train_dir = out / "train" / name
        checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"
        if not (checkpoint / "model.safetensors").is_file():
            if train_dir.exists():
                import shutil

                shutil.rmtree(train_dir)  # an interrupted run: lerobot-train refuses an existing folder
            timings[f"train_{name}_s"] = _run(
                [_bin("lerobot-train"), "--policy.type=omnivla", "--dataset.repo_id=local/sim_bench",
                 f"--dataset.root={data}", "--dataset.video_backend=pyav", "--policy.edge.preset=small",
                 "--policy.pretrained_backbones=false", f"--policy.edge.text_encoder={clip}", "--policy.device=cpu",
                 "--policy.push_to_hub=false", "--wandb.enable=false", f"--steps={cfg['steps']}",
                 f"--save_freq={cfg['steps']}", f"--batch_size={cfg['batch_size']}", "--num_workers=1",
                 f"--policy.optimizer_lr={LEARNING_RATE}", "--log_freq=50", "--seed=1000", f"--output_dir={train_dir}",
                 *extra], logs / f"train_{name}.log")
        modalities = list(TEST_MODALITIES) if name == "omni" else [name.removeprefix("specialist_")]
        eval_dir = out / "eval" / name
        if not (eval_dir / "eval_info.json").is_file():
            timings[f"eval_{name}_s"] = _run(
                sim_eval_command(checkpoint, eval_dir, modalities, size, cfg["max_steps"], cfg["eval_episodes"],
                                 args.eval_seed, env_flags), logs / f"eval_{name}.log")
        info = json.loads((eval_dir / "eval_info.json").read_text())
        results[name] = {"per_modality": {m: {"success": g["pc_success"], "progress": g["avg_sum_reward"],
                                              "episodes": g["n_episodes"]} for m, g in info["per_group"].items()},
                         "eval_s_per_episode": info["overall"]["eval_ep_s"]}

    eval_seeds = list(range(args.eval_seed, args.eval_seed + cfg["eval_episodes"]))
    expert = expert_reference(TEST_MODALITIES, eval_seeds, size, cfg["max_steps"], distances)
    table = {}
    for m in TEST_MODALITIES:
        table[m] = {"omni": results["omni"]["per_modality"][m],
                    "specialist": results[f"specialist_{m}"]["per_modality"][m],
                    "expert": expert[m]}
    summary = {
        "config": {**cfg, "learning_rate": LEARNING_RATE, "quick": args.quick, "distances_m": distances or "default",
                   "record_seeds": [args.seed, args.seed + cfg["episodes"] - 1],
                   "eval_seeds": [eval_seeds[0], eval_seeds[-1]], "preset": "small",
                   "text_encoder": "tiny random CLIP"},
        "table": table,
        "eval_s_per_episode": {name: r["eval_s_per_episode"] for name, r in results.items()},
        "env_steps_per_s": env_steps_per_second(size),
        "timings_s": timings,
        "total_s": time.perf_counter() - start,
    }
    (out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    print("\n| test modality | omni success % | omni progress | specialist success % | specialist progress "
          "| expert success % |")
    print("|---|---|---|---|---|---|")
    for m, row in table.items():
        omni, spec = row["omni"], row["specialist"]
        print(f"| {m} | {omni['success']:.0f} | {omni['progress']:.2f} | {spec['success']:.0f} "
              f"| {spec['progress']:.2f} | {row['expert']['success']:.0f} |")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
