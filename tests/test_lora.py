"""LoRA on the VLM backbone with LeRobot's own PEFT flags: `lerobot-train --policy.path=<ckpt> --peft.*`
from a saved VLM-backbone checkpoint, then `lerobot-eval` reloading base + adapter on `omnivla_replay`."""

from __future__ import annotations

import json
import re

from safetensors.torch import load_file

from lerobot_omnivla.policy.vlm.model import LORA_TARGETS, NEW_MODULES
from tests.vlm_fixture import REPO_ID, run_tool, trained_vlm


def test_lora_from_a_checkpoint_trains_and_reloads_in_lerobot_eval():
    base = trained_vlm()
    tmp, dataset = base["tmp"], base["dataset"]
    output = tmp / "lora_run"
    # The reference's LoRA: rank 32, alpha 16 (LeRobot's --peft.r defaults to 16, so pass it).
    run = run_tool(
        "lerobot-train", f"--policy.path={base['checkpoint']}", "--peft.r=32", "--peft.lora_alpha=16",
        f"--dataset.repo_id={REPO_ID}", f"--dataset.root={dataset}", "--dataset.video_backend=pyav",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", "--steps=2", "--save_freq=2",
        "--log_freq=1", "--batch_size=4", "--num_workers=0", f"--output_dir={output}", cwd=tmp)
    log = run.stdout + run.stderr
    assert "Wrapped omnivla with PEFT" in log, log[-3000:]
    adapter = output / "checkpoints" / "last" / "pretrained_model"
    peft_config = json.loads((adapter / "adapter_config.json").read_text())
    assert peft_config["r"] == 32 and peft_config["lora_alpha"] == 16
    assert peft_config["target_modules"] == LORA_TARGETS
    assert set(peft_config["modules_to_save"]) == set(NEW_MODULES)
    assert json.loads((adapter / "config.json").read_text())["use_peft"] is True

    weights = load_file(adapter / "adapter_model.safetensors")
    lora = [k for k in weights if "lora_" in k]
    # Adapters on the text model's linear layers only (4 layers x 7 projections x A and B), none on the vision tower.
    assert lora and all(re.search(r"text_model\.layers\.\d+\.", k) for k in lora)
    assert len(lora) == 4 * 7 * 2
    # The projector and heads are saved in full; the LoRA B matrices (zero at init) have been trained.
    for module in NEW_MODULES:
        assert any(f"{module}." in k and "lora_" not in k for k in weights), module
    assert any(weights[k].abs().max() > 0 for k in lora if "lora_B" in k)

    eval_dir = tmp / "lora_eval"
    run_tool("lerobot-eval", f"--policy.path={adapter}", "--policy.device=cpu", "--env.type=omnivla_replay",
             f"--env.root={dataset}", f"--env.repo_id={REPO_ID}", "--env.modalities=[pose,image]",
             "--env.episodes=[0]", "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={eval_dir}", cwd=tmp)
    info = json.loads((eval_dir / "eval_info.json").read_text())
    for modality in ("pose", "image"):
        group = info["per_group"][f"{modality}/final_waypoint_error_m"]
        assert group["n_episodes"] == 1 and 0.0 <= group["pc_success"] <= 100.0
        assert 0.0 < group["avg_sum_reward"] < 50.0
