"""Figures of `--policy.backbone=vlm`; prints JSON.

1. Parameters of the default backbone (SmolVLM2-500M-Video-Instruct with the first 16 text layers kept,
   as SmolVLA does) plus the goal-pose projector and the heads: total, and trainable with the default
   LoRA targets (rank 32 on the text model's linear layers; projector and heads in full). The model is
   built on the `meta` device (no memory, no weights). If the default's config cannot be fetched (offline),
   the same architecture is built from the published SmolVLM2-500M config values below, and the JSON says so.
2. Time of one training step (forward, backward, AdamW) and of one `select_action` for the tiny random
   SmolVLM of the tests (64x64 images) on this machine's CPU.
3. With `--device cuda`: inference latency and training step time of the default backbone (random
   weights) at the given batch sizes, bf16 autocast.

    .venv/bin/python benchmarks/vlm_params.py                       # 1 and 2 on the CPU
    .venv/bin/python benchmarks/vlm_params.py --device cuda --batch-sizes 1 8
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import tempfile
import time
from pathlib import Path

import torch

from lerobot_omnivla import schema
from lerobot_omnivla.policy.configuration_omnivla import OmniVLAConfig
from lerobot_omnivla.policy.vlm.config import DEFAULT_VLM, VLMConfig
from lerobot_omnivla.policy.vlm.model import LORA_TARGETS, NEW_MODULES

# SmolVLM2-500M-Video-Instruct's config.json (Idefics3 / SmolVLM family): SigLIP-B/16 at 512 px, pixel
# shuffle 4, SmolLM2-360M text model.
SMOLVLM2_500M = dict(
    vision_config=dict(hidden_size=768, intermediate_size=3072, num_hidden_layers=12, num_attention_heads=12,
                       image_size=512, patch_size=16),
    text_config=dict(model_type="llama", vocab_size=49280, hidden_size=960, intermediate_size=2560,
                     num_hidden_layers=32, num_attention_heads=15, num_key_value_heads=5, head_dim=64,
                     max_position_embeddings=8192, rope_theta=100000.0, rms_norm_eps=1e-5),
    scale_factor=4,
    image_token_id=49190,
)
LORA_RANK = 32


def default_backbone_folder(folder: Path) -> tuple[Path, str]:
    """A folder with the default VLM's config and a stand-in tokenizer; and where the config came from."""
    from transformers import AutoConfig, SmolVLMConfig

    from lerobot_omnivla.policy.vlm.tiny import _write_tokenizer

    try:
        config = AutoConfig.from_pretrained(DEFAULT_VLM)
        origin = f"{DEFAULT_VLM} config.json (Hub or cache)"
    except OSError:
        config = SmolVLMConfig(**SMOLVLM2_500M)
        origin = f"built offline from the published {DEFAULT_VLM} config values (the Hub is unreachable here)"
    config.save_pretrained(folder)
    _write_tokenizer(folder).save_pretrained(folder)  # the tokenizer does not change parameter counts
    return folder, origin


def parameter_figures(folder: Path) -> dict:
    from lerobot_omnivla.policy.vlm.model import OmniVLAVLM

    with torch.device("meta"):
        model = OmniVLAVLM(VLMConfig(model_name=str(folder), load_vlm_weights=False), str(folder), pretrained=False)

    def count(module) -> int:
        return sum(p.numel() for p in module.parameters())

    pattern = re.compile(LORA_TARGETS)
    lora = sum(LORA_RANK * (m.in_features + m.out_features) for name, m in model.named_modules()
               if isinstance(m, torch.nn.Linear) and pattern.fullmatch(name))
    new = sum(count(getattr(model, name)) for name in NEW_MODULES)
    vlm = model.vlm
    return {
        "total": count(model),
        "vision_tower": count(vlm.vision_model),
        "connector": count(vlm.connector),
        "text_model": count(vlm.text_model),
        "text_layers_kept": len(vlm.text_model.layers),
        "pose_projector": count(model.pose_projector),
        "action_head": count(model.action_head),
        "distance_head": count(model.distance_head),
        "lora_rank": LORA_RANK,
        "lora_adapters": lora,
        "trainable_with_lora": lora + new,
        "tokens_per_image": model.image_tokens,
        "image_size": model.image_size,
    }


def make_policy(folder: Path, device: str, dtype: str):
    from tests.policy_helpers import policy_features

    from lerobot_omnivla.policy.modeling_omnivla import OmniVLAPolicy

    inputs, outputs = policy_features()
    config = OmniVLAConfig(backbone="vlm", vlm=VLMConfig(model_name=str(folder), load_vlm_weights=False),
                           input_features=inputs, output_features=outputs, device=device, dtype=dtype,
                           push_to_hub=False)
    return OmniVLAPolicy(config).to(device)


def batch_for(batch_size: int, image_size: int, device: str) -> dict:
    from tests.policy_helpers import random_observation

    batch = random_observation(batch_size, image_size)
    batch[schema.ACTION] = torch.randn(batch_size, schema.ACTION_DIM)
    return {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def timings(policy, batch_size: int, image_size: int, device: str, repeats: int) -> dict:
    """Median ms of a training step and of select_action (after 2 warm-up calls each)."""
    batch = batch_for(batch_size, image_size, device)
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-5)
    autocast = (torch.autocast("cuda", dtype=torch.bfloat16) if device == "cuda" and policy.config.dtype == "bfloat16"
                else torch.autocast("cpu", enabled=False))
    policy.train()
    steps = []
    for i in range(repeats + 2):
        _sync(device)
        start = time.perf_counter()
        with autocast:
            loss, _ = policy.forward(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        _sync(device)
        if i >= 2:
            steps.append((time.perf_counter() - start) * 1e3)
    policy.eval()
    observation = {k: v for k, v in batch.items() if k != schema.ACTION}
    inference = []
    for i in range(repeats + 2):
        policy.reset()
        _sync(device)
        start = time.perf_counter()
        policy.select_action(observation)
        _sync(device)
        if i >= 2:
            inference.append((time.perf_counter() - start) * 1e3)
    return {"batch_size": batch_size, "train_step_ms": round(statistics.median(steps), 2),
            "select_action_ms": round(statistics.median(inference), 2), "repeats": repeats}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--repeats", type=int, default=9)
    # One intra-op thread by default: on a shared 2-core machine OpenMP workers spin against other jobs
    # and single steps swing from tens of ms to seconds.
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    result = {"machine": {"platform": platform.platform(), "processor": platform.processor(),
                          "torch_threads": torch.get_num_threads(), "torch": torch.__version__}}
    with tempfile.TemporaryDirectory() as tmp:
        folder, origin = default_backbone_folder(Path(tmp) / "default")
        result["default_backbone"] = {"config_source": origin, **parameter_figures(folder)}
        if args.device == "cpu":
            from lerobot_omnivla.policy.vlm.tiny import write_tiny_smolvlm

            tiny = write_tiny_smolvlm(Path(tmp) / "tiny")
            policy = make_policy(tiny, "cpu", "float32")
            result["tiny_cpu"] = {"parameters": sum(p.numel() for p in policy.parameters()), "image_size": 64,
                                  "runs": [timings(policy, b, 64, "cpu", args.repeats) for b in args.batch_sizes]}
        else:
            result["machine"]["gpu"] = torch.cuda.get_device_name()
            policy = make_policy(folder, "cuda", "bfloat16")
            result["default_cuda_bf16"] = {"image_size": policy.model.image_size, "runs": [
                timings(policy, b, policy.model.image_size, "cuda", args.repeats) for b in args.batch_sizes]}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
