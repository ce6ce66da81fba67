"""`omnivla-demo` (`make demo`): the whole pipeline on an embedded default, offline, on the CPU.

1. a scripted drive in MiniWorld, written in the GNM processed layout (known odometry);
2. `omnivla-convert gnm` on its train and test splits;
3. `lerobot-train --policy.type=omnivla` (small preset, `recipes/demo_edge_small.json`);
4. the checkpoint reloaded with `OmniVLAPolicy.from_pretrained`, plans predicted on held-out
   trajectories, scored against the labels and drawn into a PNG;
5. closed loop: `omnivla-sim-record` expert demonstrations with every goal modality, `lerobot-train`
   on them, and `lerobot-eval --env.type=omnivla_miniworld` on held-out rooms with pose and image
   goals (short drives; success and progress per modality in `closed_loop/eval/eval_info.json`).
   `--closed-loop-steps 0` skips it.

The CLIP text tower is a tiny random one written locally (the Hub is not needed): GNM frames carry
no language, so the language branch is never used here.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from lerobot_omnivla.demo.steps import console_script, run_logged, sim_eval_command

DEMO_DATASET = "miniworld"
SPACING_M = 0.25  # metres per frame of the scripted drive (4 Hz, 1 m/s)
DEFAULT_RECIPE = "recipes/demo_edge_small.json"
# Closed-loop part: short drives the expert finishes within the step limit (as the simulator benchmark's --quick).
CLOSED_LOOP = {"episodes": 12, "image_size": 64, "eval_episodes": 2, "max_steps": 60, "eval_seed": 1000,
               "goal_distance": (1.0, 1.8), "modalities": ["pose", "image"]}


def _recipe_path(path: str) -> Path:
    candidate = Path(path)
    if candidate.is_file():
        return candidate
    source_tree = Path(__file__).resolve().parents[3] / path  # a source checkout run from elsewhere
    if source_tree.is_file():
        return source_tree
    raise FileNotFoundError(f"training recipe {path!r} not found (run from the repository root or pass --recipe)")


def evaluate(checkpoint: Path, dataset_root: Path, out_png: Path | None = None, num_figure_frames: int = 6) -> dict:
    """Plans of the reloaded policy on every frame of a converted dataset, against the labels."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_omnivla import schema
    from lerobot_omnivla.demo.plot_plans import draw_plans
    from lerobot_omnivla.policy.configuration_omnivla import CONTEXT_FRAMES
    from lerobot_omnivla.policy.modeling_omnivla import OmniVLAPolicy

    policy = OmniVLAPolicy.from_pretrained(checkpoint)
    meta_fps = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root, video_backend="pyav").fps
    deltas = [i / meta_fps for i in range(1 - CONTEXT_FRAMES, 1)]
    dataset = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root, video_backend="pyav",
                             delta_timestamps={schema.FRONT_IMAGE: deltas})
    final_errors, mean_errors, straight_errors, figure = [], [], [], []
    picks = set(np.linspace(0, len(dataset) - 1, num_figure_frames).round().astype(int).tolist()) if out_png else set()
    for index in range(len(dataset)):
        item = dataset[index]
        batch = {k: (v.unsqueeze(0) if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()}
        plan = policy.select_action(batch)[0].view(8, 4).numpy()
        label = item[schema.ACTION].view(8, 4).numpy()
        error = np.linalg.norm(plan[:, :2] - label[:, :2], axis=1)
        final_errors.append(error[-1])
        mean_errors.append(error.mean())
        # Baseline: drive straight ahead at the drive's speed.
        straight = np.stack([SPACING_M * np.arange(1, 9), np.zeros(8)], axis=1)
        straight_errors.append(np.linalg.norm(straight - label[:, :2], axis=1)[-1])
        if index in picks:
            frame = (item[schema.FRONT_IMAGE][-1].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
            figure.append((frame, plan, label, f"frame {index}: final err {error[-1]:.2f} m"))
    if out_png:
        draw_plans([f[0] for f in figure], [f[1] for f in figure], [f[2] for f in figure], out_png,
                   titles=[f[3] for f in figure])
    return {
        "frames": len(dataset),
        "mean_waypoint_error_m": float(np.mean(mean_errors)),
        "final_waypoint_error_m": float(np.mean(final_errors)),
        "straight_line_final_error_m": float(np.mean(straight_errors)),
    }


def closed_loop(out: Path, recipe: str, text_encoder: Path, train_steps: int, seed: int) -> dict:
    """Step 5: simulated demonstrations -> lerobot-train -> lerobot-eval in omnivla_miniworld."""
    c = CLOSED_LOOP
    out.mkdir(parents=True)
    size, (near, far) = c["image_size"], c["goal_distance"]
    print("[5/5] closed loop: omnivla-sim-record, lerobot-train, lerobot-eval --env.type=omnivla_miniworld", flush=True)
    data = out / "data"
    run_logged([console_script("omnivla-sim-record"), "--root", str(data), "--repo-id", "local/omnivla_demo_sim",
                "--episodes", str(c["episodes"]), "--seed", str(seed), "--image-size", f"{size}x{size}",
                "--goal-distance", str(near), str(far), "--no-progress"], out / "record.log")
    train_dir = out / "train"
    run_logged([console_script("lerobot-train"), f"--config_path={_recipe_path(recipe)}",
                "--dataset.repo_id=local/omnivla_demo_sim", f"--dataset.root={data}", f"--output_dir={train_dir}",
                f"--policy.edge.text_encoder={text_encoder}", f"--steps={train_steps}", f"--save_freq={train_steps}"],
               out / "train.log")
    checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"
    eval_s = run_logged(sim_eval_command(checkpoint, out / "eval", c["modalities"], size, c["max_steps"],
                                         c["eval_episodes"], c["eval_seed"], [f"--env.goal_distance=[{near},{far}]"]),
                        out / "eval.log")
    info = json.loads((out / "eval" / "eval_info.json").read_text())
    return {"dataset": str(data), "checkpoint": str(checkpoint), "eval_info": str(out / "eval" / "eval_info.json"),
            "train_steps": train_steps, "eval_wall_s": round(eval_s, 1),
            "per_modality": {m: {"success_pct": g["pc_success"], "progress": g["avg_sum_reward"],
                                 "episodes": g["n_episodes"]} for m, g in info["per_group"].items()}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="omnivla-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", type=Path, default=Path("outputs/demo"))
    parser.add_argument("--recipe", default=DEFAULT_RECIPE, help="lerobot-train config (--config_path)")
    parser.add_argument("--trajectories", type=int, default=10)
    parser.add_argument("--steps-per-trajectory", type=int, default=60)
    parser.add_argument("--image-size", default="96x96", help="HxW of the converted camera streams")
    parser.add_argument("--train-steps", type=int, default=None, help="override the recipe's steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--closed-loop-steps", type=int, default=150,
                        help="training steps of the closed-loop part (0: skip it)")
    args = parser.parse_args(argv)

    from lerobot_omnivla.demo.sim_drive import write_gnm_drive
    from lerobot_omnivla.policy.edge.text_encoder import write_tiny_clip

    start = time.time()
    out = args.output_dir.resolve()
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out} is not empty: remove it or pass another --output-dir")
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir()

    print(f"[1/5] MiniWorld drive -> GNM layout in {out / 'raw'}", flush=True)
    drive = write_gnm_drive(out / "raw", dataset_name=DEMO_DATASET, num_trajectories=args.trajectories,
                            steps_per_trajectory=args.steps_per_trajectory, seed=args.seed, spacing_m=SPACING_M)

    print("[2/5] omnivla-convert gnm (train and test splits)", flush=True)
    datasets = {}
    for split in ("train", "test"):
        datasets[split] = out / f"dataset_{split}"
        run_logged([console_script("omnivla-convert"), "gnm", "--raw-dir", str(out / "raw" / DEMO_DATASET),
              "--dataset-name", DEMO_DATASET, "--waypoint-spacing", str(SPACING_M), "--split", split,
              "--repo-id", f"local/omnivla_demo_{split}", "--root", str(datasets[split]),
              "--image-size", args.image_size, "--seed", str(args.seed), "--no-progress"],
             logs / f"convert_{split}.log")

    print("[3/5] lerobot-train --policy.type=omnivla (small preset, CPU)", flush=True)
    text_encoder = write_tiny_clip(out / "text_encoder")
    train_dir = out / "train"
    command = [console_script("lerobot-train"), f"--config_path={_recipe_path(args.recipe)}",
               f"--dataset.root={datasets['train']}", f"--output_dir={train_dir}",
               f"--policy.edge.text_encoder={text_encoder}"]
    if args.train_steps is not None:
        command += [f"--steps={args.train_steps}", f"--save_freq={args.train_steps}"]
    run_logged(command, logs / "train.log")
    checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"

    print("[4/5] reload the checkpoint, predict on held-out trajectories, draw plans", flush=True)
    figure = out / "plans.png"
    scores = {"test": evaluate(checkpoint, datasets["test"], out_png=figure),
              "train": evaluate(checkpoint, datasets["train"])}
    summary = {
        "raw_gnm_layout": str(out / "raw"),
        "frames_driven": drive["num_frames"],
        "datasets": {k: str(v) for k, v in datasets.items()},
        "checkpoint": str(checkpoint),
        "figure": str(figure),
        "logs": str(logs),
        "scores": scores,
        "closed_loop": (closed_loop(out / "closed_loop", args.recipe, text_encoder, args.closed_loop_steps, args.seed)
                        if args.closed_loop_steps > 0 else None),
        "seconds": round(time.time() - start, 1),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
