"""Streaming inference of OmniVLA-edge at batch 1: one policy step per camera frame, with caches.

The released model re-encodes all six context frames and runs every goal branch on every step. In
a closed loop most of that work repeats itself. What each token depends on decides what may be
cached (every cache is exact: the plan equals the uncached forward to float rounding):

| token | depends on | kept |
|---|---|---|
| context frame t-k | that frame only | its token, computed once when the frame arrives, reused for the next 5 steps |
| goal pose | the normalised pose (x/spacing, y/spacing, cos, sin) | the token, while those 4 numbers are unchanged |
| goal image | cat(current frame, goal image): early fusion (reference 1.3) | nothing of the token: the current frame changes every step. Only the goal image's resize and normalisation, while its pixels are unchanged |
| satellite | cat(current tile, goal tile, current frame) | nothing: the current frame is in it |
| language | FiLM of the current frame, conditioned by the text | the CLIP text features per prompt (`TextEncoder`) and the FiLM generator's scale and shift, while the text features are unchanged; the FiLM trunk runs on each frame |

A masked modality's branch does not run, its token is not built, and it is left out of the
transformer's sequence: a key-padded token gets zero attention weight and its output is excluded from
the masked mean, so dropping it is exact (`OmniVLAEdge.decode_used`). The transformer runs with its
weights packed once for oneDNN (`PackedTransformer`: ~2x on this memory-bound stack at batch 1), and
the CNNs run as channels-last copies with BatchNorm folded into their convolutions (`FoldedCopy`).
The goal's towers (goal image, satellite, FiLM) run in a worker thread while the new frame is encoded.

(The goal half of the goal-image tower's first convolution is goal-only, since that convolution is
linear and has no bias; it is under 3% of the tower and splitting it would change the summation
order, so it is not cached.)

`EdgeStep` is the same step as a pure function of tensors, with the context cache as an explicit input
and output, for ONNX export (`omnivla-export-onnx`).
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import torch
from torch import nn

from lerobot_omnivla import schema
from lerobot_omnivla.policy.configuration_omnivla import CONTEXT_FRAMES
from lerobot_omnivla.policy.edge.folded import FoldedCopy
from lerobot_omnivla.policy.edge.image_tower import imagenet_normalize, resize_normalize
from lerobot_omnivla.policy.edge.model import OmniVLAEdge
from lerobot_omnivla.policy.edge.packed_transformer import PackedTransformer


class _ValueCache:
    """One entry: a value computed from `key`, reused while a new key is exactly equal to it."""

    def __init__(self):
        self.key: torch.Tensor | None = None
        self.value = None

    def get(self, key: torch.Tensor, compute):
        if (self.key is None or self.key.shape != key.shape or self.key.device != key.device
                or not torch.equal(self.key, key)):
            self.value = compute(key)
            self.key = key.clone()  # the caller may reuse its buffer for the next step
        return self.value

    def clear(self) -> None:
        self.key = self.value = None


class StreamingEdge:
    """Batch-1 streaming steps of an `OmniVLAEdge` (in eval mode).

    Each `step` takes the new camera frame and the goal of this step; call `reset` at the start of an
    episode (the first frame fills the whole context, as the reference does). The caches hold
    inference tensors and are private to this object.
    """

    def __init__(self, model: OmniVLAEdge, image_size: int, film_image_size: int, context_frames: int = CONTEXT_FRAMES):
        self.model = model
        self.image_size = image_size
        self.film_image_size = film_image_size
        self.context_frames = context_frames
        self.frame_tokens: deque[torch.Tensor] = deque(maxlen=context_frames)
        self._pose = _ValueCache()
        self._goal_image = _ValueCache()
        self._film = _ValueCache()
        # Inference copies, rebuilt when the model's weights change: see folded.py, packed_transformer.py.
        self._packed = PackedTransformer(model.transformer)
        self._towers = {name: FoldedCopy(getattr(model, name))
                        for name in ("obs_encoder", "goal_image_encoder", "satellite_encoder", "film")}
        self.reset()

    def reset(self) -> None:
        """Drop the context tokens and every goal cache."""
        self.frame_tokens.clear()
        for cache in (self._pose, self._goal_image, self._film):
            cache.clear()

    @property
    def cached(self) -> dict[str, int]:
        """How many entries each cache holds (0 after `reset`)."""
        return {"frame_tokens": len(self.frame_tokens), "goal_pose": int(self._pose.key is not None),
                "goal_image": int(self._goal_image.key is not None), "film": int(self._film.key is not None)}

    @torch.inference_mode()
    def step(self, frame: torch.Tensor, modality_id: int, goal_pose: torch.Tensor | None = None,
             goal_image: torch.Tensor | None = None, text_features: torch.Tensor | None = None,
             satellite: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One policy step. Returns the plan (1, 8, 4) in normalised units and the distance (1, 1).

        frame: (1, 3, H, W) current camera frame, RGB in [0, 1], any size (resized here).
        goal_pose: (1, 4) x/spacing, y/spacing, cos, sin in the robot frame, if the modality uses it.
        goal_image: (1, 3, h, w) RGB in [0, 1], if the modality uses it (None: a zero model input).
        text_features: (1, text_dim) CLIP features of the prompt, if the modality uses language.
        satellite: (1, 6, S, S) ImageNet-normalised current and goal tiles (None: zeros).
        """
        if self.model.training:
            raise RuntimeError("streaming inference needs the model in eval mode (dropout would break the caches)")
        if frame.shape[0] != 1:
            raise ValueError(f"streaming inference runs at batch 1; got a frame batch of {frame.shape[0]}")
        uses = dict(zip(schema.GOAL_MODALITIES, schema.MODALITIES[modality_id].uses, strict=True))
        model = self.model
        current = resize_normalize(frame, self.image_size)
        if uses["pose"]:  # required inputs are checked before any work is started
            pose = _required(goal_pose, "goal_pose", modality_id)
        if uses["language"]:
            text = _required(text_features, "text_features", modality_id)

        def goal_image_branches() -> dict[str, torch.Tensor]:
            """The towers that see a goal image, a tile or the FiLM frame (they do not need the context)."""
            tokens = {}
            with torch.inference_mode():
                if uses["image"]:
                    if goal_image is None:
                        target = torch.zeros_like(current)
                    else:
                        target = self._goal_image.get(goal_image, lambda g: resize_normalize(g, self.image_size))
                    tokens["image"] = model.encode_goal_image(current, target, tower=self._towers["goal_image_encoder"])
                if uses["satellite"]:
                    tiles = satellite if satellite is not None else current.new_zeros(1, 6, *current.shape[-2:])
                    tokens["satellite"] = model.encode_satellite(current, tiles, tower=self._towers["satellite_encoder"])
                if uses["language"]:
                    params = self._film.get(text, model.film.condition)
                    film_image = resize_normalize(frame, self.film_image_size)
                    tokens["language"] = model.encode_language(film_image, film_params=params, film=self._towers["film"])
            return tokens

        # At batch 1 a tower barely uses a second core (its maps are 3x3 to 48x48), so the goal's towers run
        # in a worker thread while this thread encodes the new frame: the image step went 72 -> ~58 ms
        # on 2 cores (two B0 towers: 42 -> 28 ms). The ops are the same, so is the result.
        pending = (_goal_worker().submit(goal_image_branches)
                   if uses["image"] or uses["satellite"] or uses["language"] else None)
        token = self._towers["obs_encoder"](current)  # the only context-tower pass of this step
        if not self.frame_tokens:
            self.frame_tokens.extend([token] * self.context_frames)
        else:
            self.frame_tokens.append(token)
        context = torch.stack(list(self.frame_tokens), dim=1)

        goal_tokens: dict[str, torch.Tensor] = {}
        if uses["pose"]:
            goal_tokens["pose"] = self._pose.get(pose, model.encode_goal_pose)
        if pending is not None:
            goal_tokens.update(pending.result())
        ids = torch.tensor([modality_id], device=frame.device)
        return model.decode_used(context, goal_tokens, ids, transformer=self._packed.run)


_GOAL_WORKER: ThreadPoolExecutor | None = None


def _forget_worker_after_fork() -> None:
    # A forked child has no copy of the worker thread: it must start its own, not queue work to a dead one.
    global _GOAL_WORKER
    _GOAL_WORKER = None


os.register_at_fork(after_in_child=_forget_worker_after_fork)


def _goal_worker() -> ThreadPoolExecutor:
    """One worker thread per process for the goal towers (module-level: policies stay deep-copyable)."""
    global _GOAL_WORKER
    if _GOAL_WORKER is None:
        _GOAL_WORKER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="omnivla-goal-towers")
    return _GOAL_WORKER


def _required(value: torch.Tensor | None, name: str, modality_id: int) -> torch.Tensor:
    if value is None:
        raise ValueError(f"modality {modality_id} ({schema.MODALITIES[modality_id].name}) needs {name}")
    return value


# ------------------------------------------------------------------------------------------------
# The step as a pure function of tensors (ONNX)
# ------------------------------------------------------------------------------------------------
def step_input_names(modality_id: int | None) -> list[str]:
    """Graph inputs of `EdgeStep` for a fixed modality id, or for any id (None: every branch)."""
    names = ["frame", "frame_cache", "cache_valid", "waypoint_spacing"]
    uses = (dict.fromkeys(schema.GOAL_MODALITIES, True) if modality_id is None
            else dict(zip(schema.GOAL_MODALITIES, schema.MODALITIES[modality_id].uses, strict=True)))
    if uses["pose"]:
        names.append("goal_pose")
    if uses["image"]:
        names.append("goal_image")
    if uses["language"]:
        names += ["film_image", "text_features"]
    if uses["satellite"]:
        names.append("satellite")
    if modality_id is None:
        names.append("modality_id")
    return names


STEP_OUTPUT_NAMES = ["plan", "distance", "next_frame_cache"]


class EdgeStep(nn.Module):
    """One streaming step with the context cache as an explicit input and output.

    Inputs (batch 1; `step_input_names` gives the subset for a modality):
      frame (1, 3, S, S): current camera frame, RGB in [0, 1], already resized to the model size S;
      frame_cache (1, T-1, d): tokens of the previous T-1 = 5 frames, oldest first (the
        `next_frame_cache` output of the previous step);
      cache_valid (1,): 1 when frame_cache holds the previous frames, 0 at an episode's first step
        (the current frame's token then fills the whole context, as `StreamingEdge` does);
      waypoint_spacing (1, 1): metres per normalised waypoint unit;
      goal_pose (1, 4): x, y in metres and cos, sin of the goal heading, robot frame;
      goal_image (1, 3, S, S) RGB in [0, 1]; film_image (1, 3, F, F): the current frame at the
        FiLM size, RGB in [0, 1]; text_features (1, text_dim): CLIP features of the prompt;
      satellite (1, 6, S, S): current then goal satellite tile, RGB in [0, 1];
      modality_id (1,) int64 (general graph only).
    Outputs: plan (1, 32) metres (x, y, cos, sin per waypoint), distance (1, 1) in steps,
      next_frame_cache (1, T-1, d).

    With a fixed modality only its branches are in the graph and the sequence holds only its tokens;
    with `modality_id=None` every branch runs and the modality's key-padding mask is looked up.
    """

    def __init__(self, model: OmniVLAEdge, modality_id: int | None):
        super().__init__()
        self.model = model
        self.modality_id = modality_id
        self.input_names = step_input_names(modality_id)

    def forward(self, *tensors: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        inputs = dict(zip(self.input_names, tensors, strict=True))
        model = self.model
        current = imagenet_normalize(inputs["frame"])
        token = model.obs_encoder(current).unsqueeze(1)  # (1, 1, d)
        cache = inputs["frame_cache"]
        valid = inputs["cache_valid"].view(1, 1, 1) > 0.5
        cache = torch.where(valid, cache, token.expand_as(cache))
        context = torch.cat((cache, token), dim=1)
        spacing = inputs["waypoint_spacing"].view(1, 1)

        tokens: dict[str, torch.Tensor] = {}
        if "goal_pose" in inputs:
            pose = inputs["goal_pose"]
            tokens["pose"] = model.encode_goal_pose(torch.cat((pose[:, :2] / spacing, pose[:, 2:]), dim=1))
        if "goal_image" in inputs:
            tokens["image"] = model.encode_goal_image(current, imagenet_normalize(inputs["goal_image"]))
        if "satellite" in inputs:
            side = current.shape[-2:]
            tiles = imagenet_normalize(inputs["satellite"].view(1, 2, 3, *side)).view(1, 6, *side)
            tokens["satellite"] = model.encode_satellite(current, tiles)
        if "text_features" in inputs:
            film_image = imagenet_normalize(inputs["film_image"])
            tokens["language"] = model.encode_language(film_image, inputs["text_features"])

        if self.modality_id is None:
            plan, distance = model.decode(context, tokens, inputs["modality_id"].view(1))
        else:
            ids = torch.full((1,), self.modality_id, dtype=torch.long, device=current.device)
            plan, distance = model.decode_used(context, tokens, ids)
        metres = torch.cat((plan[..., :2] * spacing.unsqueeze(1), plan[..., 2:]), dim=-1)
        return metres.flatten(1), distance, context[:, 1:]
