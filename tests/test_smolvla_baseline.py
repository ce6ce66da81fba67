"""The SmolVLA baseline: LeRobot's own `--policy.type=smolvla` from `recipes/smolvla_baseline.json` on a
converted fixture (goal image as a second camera, goal pose as `observation.state`, language in `task`),
on a locally built tiny SmolVLM, then scored by `lerobot-eval` on `omnivla_replay` like OmniVLA."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from lerobot.datasets import LeRobotDataset

from lerobot_omnivla import schema
from lerobot_omnivla.policy.vlm.smolvla_baseline import STATE, add_state_column
from tests.vlm_fixture import REPO_ID, converted_dataset, run_tool, tiny_vlm

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "smolvla_baseline.json"


def test_smolvla_recipe_trains_on_a_converted_dataset_and_scores_in_lerobot_eval():
    tmp, dataset = converted_dataset()
    state_dataset = add_state_column(dataset, REPO_ID, tmp / "dataset_smolvla")
    copy = LeRobotDataset(REPO_ID, root=state_dataset, video_backend="pyav")
    original = LeRobotDataset(REPO_ID, root=dataset, video_backend="pyav")
    assert copy.num_frames == original.num_frames and STATE in copy.meta.features
    for index in (0, copy.num_frames - 1):
        torch.testing.assert_close(copy[index][STATE], original[index][schema.GOAL_POSE], rtol=0, atol=0)
        torch.testing.assert_close(copy[index][schema.GOAL_IMAGE], original[index][schema.GOAL_IMAGE])
    assert copy.meta.stats[STATE]["mean"].tolist() == original.meta.stats[schema.GOAL_POSE]["mean"].tolist()

    output = tmp / "smolvla_run"
    run = run_tool(
        "lerobot-train", f"--config_path={RECIPE}", f"--dataset.repo_id={REPO_ID}", f"--dataset.root={state_dataset}",
        f"--policy.vlm_model_name={tiny_vlm()}", "--policy.load_vlm_weights=false",
        "--policy.resize_imgs_with_padding=[64,64]", "--policy.device=cpu", "--steps=2", "--save_freq=2",
        "--log_freq=1", "--batch_size=2", "--num_workers=0", f"--output_dir={output}", cwd=tmp)
    assert "step:2" in (run.stdout + run.stderr).replace(" ", "")
    model = output / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((model / "config.json").read_text())
    assert config["type"] == "smolvla"
    assert set(config["input_features"]) >= {schema.FRONT_IMAGE, schema.GOAL_IMAGE, STATE}
    assert config["output_features"]["action"]["shape"] == [schema.ACTION_DIM]

    # At evaluation the env serves observation.goal_pose; LeRobot's --rename_map applies with a checkpoint.
    eval_dir = tmp / "smolvla_eval"
    run_tool("lerobot-eval", f"--policy.path={model}", "--policy.device=cpu", "--env.type=omnivla_replay",
             f"--env.root={dataset}", f"--env.repo_id={REPO_ID}", "--env.modalities=[pose]", "--env.episodes=[0]",
             '--rename_map={"observation.goal_pose": "observation.state"}', "--eval.n_episodes=1",
             "--eval.batch_size=1", f"--output_dir={eval_dir}", cwd=tmp)
    info = json.loads((eval_dir / "eval_info.json").read_text())
    group = info["per_group"]["pose/final_waypoint_error_m"]
    assert group["n_episodes"] == 1 and group["avg_sum_reward"] > 0.0
