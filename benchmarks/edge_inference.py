"""Step latency of OmniVLA-edge at batch 1 on CPU threads: full forward, streaming, onnxruntime (prints JSON).

The released configuration with random weights (latency does not depend on the values) and a random
CLIP text tower of ViT-B/32's size, since the Hub is out of reach. One step = one new camera frame
(224x224, as the datasets store them) and the goal; the prompt's CLIP features are cached per prompt
in every mode, as in deployment (`clip_text_ms` is the cost of a new prompt). Goals: pose (modality
4), image (6) and language (7). Modes, each the median over `--steps` steps after 3 warm-up steps,
timed in blocks of 5 steps of each mode in turn on the same frames (load from other jobs hits them alike):

- `full_forward`: the released model's way: resize and encode all six context frames, run every
  goal branch (pose, satellite, goal image, FiLM language) whether masked or not, then decode (the
  prompt's CLIP features cached: the conservative baseline the targets are checked against);
- `released_runner`: `full_forward` plus CLIP `encode_text` of the prompt padded to 77 tokens on
  every step, as the reference's `run_omnivla_edge.py` does (reference 6, issue #14);
- `uncached`: `select_action` with `streaming_inference=false`: six frames re-encoded, only the
  modality's branches run;
- `streaming`: `select_action` at batch 1 (policy/edge/streaming.py);
- `streaming_onnxruntime_backend`: `select_action` with `--policy.inference_backend=onnxruntime`
  (policy/edge/onnx_streaming.py: the exported step of that modality, built on the first call);
- `onnxruntime`: the step exported for that modality (`omnivla-export-onnx --modality ...`), CPU
  execution provider with the same thread count; the frame's resizes are included, as in `streaming`.

    .venv/bin/python benchmarks/edge_inference.py [--preset released|small] [--steps 30] [--threads 2]
"""

from __future__ import annotations

import os

# Idle OpenMP workers sleep instead of spinning. On a CPU shared with other processes (other jobs
# here, other nodes on a robot) spinning workers fight for the cores: with the default policy a
# small model's step went from ~40 ms to 0.2-5 s under load. Must be set before torch loads OpenMP;
# an OMP_WAIT_POLICY from the environment wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from lerobot_omnivla import schema  # noqa: E402
from lerobot_omnivla.policy.configuration_omnivla import CONTEXT_FRAMES  # noqa: E402
from lerobot_omnivla.policy.edge.image_tower import resize_normalize  # noqa: E402
from lerobot_omnivla.policy.edge.model import EdgeInputs  # noqa: E402
from lerobot_omnivla.policy.edge.text_encoder import write_tiny_clip  # noqa: E402
from tests.policy_helpers import make_policy  # noqa: E402

GOALS = {"pose": [1.0, 0.0, 0.0, 0.0], "image": [0.0, 1.0, 0.0, 0.0], "language": [0.0, 0.0, 1.0, 0.0]}
MODALITY = {"pose": "pose", "image": "image", "language": "language"}
PROMPT = "move toward the red box"
WARMUP = 3


def observations(goal: str, steps: int, image_size: int):
    """A new random camera frame each step; the goal stays the same."""
    g = torch.Generator().manual_seed(0)
    goal_image = torch.rand(1, 3, image_size, image_size, generator=g)
    for _ in range(steps):
        yield {
            schema.FRONT_IMAGE: torch.rand(1, 3, image_size, image_size, generator=g),
            schema.GOAL_IMAGE: goal_image,
            schema.GOAL_POSE: torch.tensor([[3.0, 1.0, 0.8, 0.6]]),
            schema.GOAL_MASK: torch.tensor([GOALS[goal]]),
            schema.WAYPOINT_SPACING: torch.full((1, 1), 0.1),
            schema.TASK: [PROMPT],
        }


def summary(times: list[float]) -> dict:
    return {"median_ms": round(statistics.median(times), 2), "min_ms": round(min(times), 2),
            "max_ms": round(max(times), 2), "steps": len(times)}


def full_forward_step(policy, goal: str, encode_text: bool = False):
    """The released model's step: six frames re-encoded and every branch run, masked or not.

    `encode_text`: also run CLIP on the prompt (77 tokens) each step, as the released runner does.
    """
    edge = policy.config.edge
    modality_id = torch.tensor([schema.MODALITY_BY_NAME[MODALITY[goal]].id])
    context: list[torch.Tensor] = []

    @torch.no_grad()
    def step(obs):
        frame = obs[schema.FRONT_IMAGE]
        context[:] = (context or [frame] * (CONTEXT_FRAMES - 1))[-(CONTEXT_FRAMES - 1):] + [frame]
        spacing = obs[schema.WAYPOINT_SPACING]
        pose = obs[schema.GOAL_POSE]
        inputs = EdgeInputs(
            context=resize_normalize(torch.cat(context), edge.image_size).unsqueeze(0),
            goal_pose=torch.cat((pose[:, :2] / spacing, pose[:, 2:]), dim=1),
            goal_image=resize_normalize(obs[schema.GOAL_IMAGE], edge.image_size),
            satellite=torch.zeros(1, 6, edge.image_size, edge.image_size),
            film_image=resize_normalize(frame, edge.film_image_size),
            text_features=(clip_features(policy, obs[schema.TASK]) if encode_text
                           else policy.text_encoder(obs[schema.TASK])),
            modality_id=modality_id,
        )
        policy.model(inputs, all_branches=True)

    return step


def clip_features(policy, prompts: list[str]) -> torch.Tensor:
    """CLIP text features without the cache, padded to 77 tokens like OpenAI CLIP's `tokenize`."""
    encoder = policy.text_encoder
    tokens = encoder.tokenizer(prompts, padding="max_length", truncation=True, max_length=encoder.max_tokens,
                               return_tensors="pt")
    return encoder.model(**tokens).text_embeds


def select_action_step(policy, goal: str, streaming: bool, backend: str = "torch"):
    """`select_action` with or without streaming, by `backend`. Each keeps its own context, so the calls interleave."""
    def step(obs):
        policy.config.streaming_inference = streaming
        policy.config.inference_backend = backend
        policy.select_action(obs)

    return step


def onnx_step(policy, goal: str, folder: Path, threads: int):
    """The exported step for this goal's modality under onnxruntime; returns (step, export facts)."""
    from lerobot_omnivla.export_onnx import export_step, onnx_session

    modality_id = schema.MODALITY_BY_NAME[MODALITY[goal]].id
    path = folder / f"edge_{goal}.onnx"
    start = time.perf_counter()
    names = export_step(policy, path, modality_id)
    facts = {"export_s": round(time.perf_counter() - start, 1), "file_mb": round(path.stat().st_size / 1e6, 1)}
    session = onnx_session(path, threads=threads, spinning=os.environ.get("OMP_WAIT_POLICY", "").upper() != "PASSIVE")
    edge = policy.config.edge
    state = {"cache": np.zeros((1, CONTEXT_FRAMES - 1, edge.token_dim), np.float32), "valid": 0.0}
    text = policy.text_encoder([PROMPT]).numpy()

    def resize(images, size):
        return F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False, antialias=True).numpy()

    def step(obs):
        frame = obs[schema.FRONT_IMAGE]
        values = {"frame": resize(frame, edge.image_size), "frame_cache": state["cache"],
                  "cache_valid": np.array([state["valid"]], np.float32),
                  "waypoint_spacing": obs[schema.WAYPOINT_SPACING].numpy(), "goal_pose": obs[schema.GOAL_POSE].numpy()}
        if "goal_image" in names:
            values["goal_image"] = resize(obs[schema.GOAL_IMAGE], edge.image_size)
        if "film_image" in names:
            values["film_image"] = resize(frame, edge.film_image_size)
            values["text_features"] = text
        _, _, state["cache"] = session.run(None, {n: values[n] for n in names})
        state["valid"] = 1.0

    return step, facts


def interleaved(modes: dict, goal: str, steps: int, image_size: int, block: int = 5) -> dict[str, list[float]]:
    """Time every mode on the same frames, `block` steps of each mode in turn.

    Load from other processes then hits all modes alike, while each mode still runs a few steps in a
    row, as on a robot. The first `WARMUP` steps of each mode are not timed.
    """
    frames = list(observations(goal, steps + WARMUP, image_size))
    times = {name: [] for name in modes}
    for start in range(0, len(frames), block):
        for name, step in modes.items():
            for i in range(start, min(start + block, len(frames))):
                begin = time.perf_counter()
                step(frames[i])
                if i >= WARMUP:
                    times[name].append((time.perf_counter() - begin) * 1000)
    return times


def clip_text_ms(policy) -> float:
    policy.text_encoder.clear_cache()
    start = time.perf_counter()
    policy.text_encoder(["a prompt the cache has not seen"])
    return round((time.perf_counter() - start) * 1000, 2)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="released", choices=["released", "small"])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--image-size", type=int, default=224, help="camera frames as the datasets store them")
    parser.add_argument("--no-onnx", action="store_true", help="skip the onnxruntime measurements")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as folder:
        clip = write_tiny_clip(Path(folder) / "clip", hidden_size=512, projection_dim=512, layers=12, heads=8)
        policy = make_policy(clip, preset=args.preset).eval()
        # nn.TransformerEncoder starts its layers as copies of one layer; the ONNX exporter would store
        # identical weights once. Distinct layers, as in a trained checkpoint, keep the comparison fair.
        for layer in policy.model.transformer.layers:
            for parameter in layer.parameters():
                if parameter.ndim == 2:
                    torch.nn.init.xavier_uniform_(parameter)
        results = {}
        for goal in GOALS:
            policy.config.inference_modality = MODALITY[goal]
            policy.reset()
            modes = {"full_forward": full_forward_step(policy, goal),
                     "released_runner": full_forward_step(policy, goal, encode_text=True),
                     "uncached": select_action_step(policy, goal, streaming=False),
                     "streaming": select_action_step(policy, goal, streaming=True)}
            facts = {}
            if not args.no_onnx:
                modes["streaming_onnxruntime_backend"] = select_action_step(policy, goal, True, "onnxruntime")
                modes["onnxruntime"], facts = onnx_step(policy, goal, Path(folder), args.threads)
            row = {name: summary(t) for name, t in interleaved(modes, goal, args.steps, args.image_size).items()}
            if facts:
                row["onnxruntime"].update(facts)
            streaming = row["streaming"]["median_ms"]
            row["speedup_streaming_vs_full_forward"] = round(row["full_forward"]["median_ms"] / streaming, 2)
            row["speedup_streaming_vs_released_runner"] = round(row["released_runner"]["median_ms"] / streaming, 2)
            row["speedup_streaming_vs_uncached"] = round(row["uncached"]["median_ms"] / streaming, 2)
            if "onnxruntime" in row:
                row["speedup_onnxruntime_backend_vs_full_forward"] = round(
                    row["full_forward"]["median_ms"] / row["streaming_onnxruntime_backend"]["median_ms"], 2)
                row["speedup_onnxruntime_vs_full_forward"] = round(
                    row["full_forward"]["median_ms"] / row["onnxruntime"]["median_ms"], 2)
            results[goal] = row
        targets = {"pose": 4.0, "image": 4.0, "language": 2.0}
        print(json.dumps({
            "benchmark": "edge_inference",
            "preset": args.preset,
            "parameters": sum(p.numel() for p in policy.model.parameters()),
            "batch_size": 1,
            "threads": args.threads,
            "camera_image_size": args.image_size,
            "clip_text_ms": clip_text_ms(policy),
            "results": results,
            "targets_streaming_vs_full_forward": {
                goal: {"target": t, "met": results[goal]["speedup_streaming_vs_full_forward"] >= t}
                for goal, t in targets.items()},
            "targets_onnxruntime_vs_full_forward": {
                goal: {"target": t, "met": results[goal]["speedup_onnxruntime_vs_full_forward"] >= t}
                for goal, t in targets.items() if "speedup_onnxruntime_vs_full_forward" in results[goal]},
            "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
                        "load_average_before": [round(x, 2) for x in load_before],
                        "load_average_after": [round(x, 2) for x in os.getloadavg()],
                        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
                        "torch": torch.__version__, "cuda": torch.cuda.is_available()},
        }, indent=2))


if __name__ == "__main__":
    main()
