"""The `omnivla` policy for LeRobot: batches in, 8-waypoint plans out.

Data flow (DESIGN.md section 3 columns):
    observation.images.front (context frames)  ┐
    observation.goal_pose / images.goal / task ├─> modality id (dropout in training, mask at inference)
    observation.goal_mask, object_goal         ┘        │
                                         EdgeInputs ──> OmniVLAEdge ──> plan (normalised units)
                     (--policy.backbone=vlm: current frame, goal ──> OmniVLAVLM, policy/vlm/)
    plan * observation.waypoint_spacing ──> action (B, 32): x, y [m], cos, sin per waypoint, robot frame

`forward` returns the training loss and its terms; `select_action` keeps the last
`CONTEXT_FRAMES` frames at the policy rate (one call = one policy step) and returns the plan.
"""

from __future__ import annotations

import contextlib
import os
from collections import deque
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy

from lerobot_omnivla import schema
from lerobot_omnivla.policy.configuration_omnivla import CONTEXT_FRAMES, OmniVLAConfig
from lerobot_omnivla.policy.edge.image_tower import resize_normalize
from lerobot_omnivla.policy.edge.model import EdgeInputs, OmniVLAEdge
from lerobot_omnivla.policy.edge.streaming import StreamingEdge
from lerobot_omnivla.policy.edge.text_encoder import CHECKPOINT_SUBFOLDER, TextEncoder
from lerobot_omnivla.policy.losses import compute_loss_terms, masked_mean, per_modality_mse
from lerobot_omnivla.policy.modality import inference_modality_ids, modality_uses, sample_modality_ids
from lerobot_omnivla.policy.vlm.loading import CHECKPOINT_SUBFOLDER as VLM_SUBFOLDER


def _last_step(value: torch.Tensor, feature_ndim: int) -> torch.Tensor:
    """(B, T, *feature) -> (B, *feature); (B, *feature) is returned as is."""
    return value[:, -1] if value.ndim == feature_ndim + 2 else value


# (N, 3, H, W) in [0, 1] -> (N, 3, size, size), ImageNet-normalised (shared with streaming inference).
_resize = resize_normalize


class OmniVLAPolicy(PreTrainedPolicy):
    config_class = OmniVLAConfig
    name = "omnivla"

    def __init__(self, config: OmniVLAConfig, dataset_stats=None, dataset_meta=None, text_encoder_dir=None,
                 vlm_dir=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        # The modalities modality dropout can draw, in id order: the per-modality log keys (a fixed set).
        drawable = {name for table in (config.modality_weights, config.object_goal_modality_weights)
                    for name, weight in table.items() if weight > 0}
        self._logged_modalities = [m.name for m in schema.MODALITIES if m.name in drawable]
        if config.backbone == "vlm":
            from lerobot_omnivla.policy.vlm.model import OmniVLAVLM

            # From a checkpoint the VLM's weights come with model.safetensors: build it, don't load it.
            self.model = OmniVLAVLM(config.vlm, str(vlm_dir) if vlm_dir is not None else config.vlm.model_name,
                                    pretrained=config.vlm.load_vlm_weights and config.pretrained_backbones
                                    and vlm_dir is None)
            self.text_encoder = self._stream = None
            self.reset()
            return
        source = str(text_encoder_dir) if text_encoder_dir is not None else config.edge.text_encoder
        # From a checkpoint the tower's weights come with model.safetensors: build it, don't load it.
        self.text_encoder = TextEncoder(source, pretrained=config.pretrained_backbones and text_encoder_dir is None,
                                        max_tokens=config.edge.max_text_tokens)
        self.model = OmniVLAEdge(config.edge, text_dim=self.text_encoder.dim, pretrained=config.pretrained_backbones)
        # Not a submodule: it only holds a reference to self.model and its per-episode caches.
        self._stream = StreamingEdge(self.model, config.edge.image_size, config.edge.film_image_size)
        self._onnx = None  # OnnxStreaming, built on the first onnxruntime step
        self.reset()

    # --- checkpoints -----------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, **kwargs):
        """LeRobot's loader, plus the text tower's config and tokenizer saved in the checkpoint."""
        path = str(pretrained_name_or_path)
        if os.path.isdir(path):
            folder = Path(path)
        else:
            from huggingface_hub import snapshot_download

            folder = Path(snapshot_download(repo_id=path, allow_patterns=[f"{CHECKPOINT_SUBFOLDER}/*",
                                                                          f"{VLM_SUBFOLDER}/*"],
                                            revision=kwargs.get("revision")))
        text_dir = folder / CHECKPOINT_SUBFOLDER
        if text_dir.is_dir():
            kwargs["text_encoder_dir"] = text_dir
        if (folder / VLM_SUBFOLDER).is_dir():
            kwargs["vlm_dir"] = folder / VLM_SUBFOLDER
        if config is None:
            from lerobot.configs.policies import PreTrainedConfig

            config = PreTrainedConfig.from_pretrained(path, revision=kwargs.get("revision"))
        # Every weight comes from the checkpoint: never fetch ImageNet or CLIP weights again.
        config.pretrained_backbones = False
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    def _save_pretrained(self, save_directory: Path, state_dict=None) -> None:
        super()._save_pretrained(save_directory, state_dict=state_dict)
        if self.config.backbone == "vlm":
            self.model.save_files(Path(save_directory) / VLM_SUBFOLDER)
        else:
            self.text_encoder.save_files(Path(save_directory) / CHECKPOINT_SUBFOLDER)

    def _get_default_peft_targets(self) -> dict | None:
        """LoRA targets of the VLM backbone: the language model's linear layers (reference 2.6), with the
        goal-pose projector and the heads trained in full. The edge backbone has no default."""
        if self.config.backbone != "vlm":
            return None
        from lerobot_omnivla.policy.vlm.model import LORA_TARGETS, NEW_MODULES

        return {"target_modules": LORA_TARGETS, "modules_to_save": list(NEW_MODULES)}

    def get_optim_params(self):
        return [p for p in self.parameters() if p.requires_grad]  # the CLIP tower stays frozen

    def reset(self) -> None:
        """Forget the context frames and drop every inference cache (call at the start of every episode)."""
        self._context: deque[torch.Tensor] = deque(maxlen=CONTEXT_FRAMES)
        if self._stream is not None:
            self._stream.reset()
        if getattr(self, "_onnx", None) is not None:
            self._onnx.reset()
        if self.text_encoder is not None:
            self.text_encoder.clear_cache()

    # --- batch -> model inputs -------------------------------------------------------------------
    def _goal_mask(self, batch: dict, batch_size: int, device: torch.device) -> torch.Tensor:
        """(B, 4) availability: the batch's observation.goal_mask, or inferred from what is present."""
        if schema.GOAL_MASK in batch:
            return _last_step(batch[schema.GOAL_MASK], 1).float()
        prompts = self._prompts(batch, batch_size)
        mask = torch.zeros(batch_size, len(schema.GOAL_MODALITIES), device=device)
        mask[:, schema.MASK_POSE] = float(schema.GOAL_POSE in batch)
        mask[:, schema.MASK_IMAGE] = float(schema.GOAL_IMAGE in batch)
        mask[:, schema.MASK_LANGUAGE] = torch.tensor([p != schema.NO_LANGUAGE for p in prompts], device=device).float()
        return mask

    @staticmethod
    def _prompts(batch: dict, batch_size: int) -> list[str]:
        task = batch.get(schema.TASK)
        if task is None:
            return [schema.NO_LANGUAGE] * batch_size
        if isinstance(task, str):
            return [task] * batch_size
        return [t if t else schema.NO_LANGUAGE for t in task]

    @staticmethod
    def _vector(batch: dict, key: str, dim: int, batch_size: int, device, default: float = 0.0) -> torch.Tensor:
        """(B, dim) last step of a vector feature, or `default` where the batch lacks it.

        LeRobot returns shape-(1,) features without their feature axis: (B,) per step, (B, T) with
        a time axis.
        """
        if key not in batch:
            return torch.full((batch_size, dim), default, device=device)
        value = batch[key].float()
        if value.ndim == 3 or (dim == 1 and value.ndim == 2):
            value = value[:, -1]
        return value.reshape(batch_size, dim)

    def _goal_pose(self, batch: dict, batch_size: int, device, spacing: torch.Tensor) -> torch.Tensor:
        """(B, 4) goal pose in normalised units: x/spacing, y/spacing, cos, sin."""
        goal_pose = self._vector(batch, schema.GOAL_POSE, 4, batch_size, device)
        return torch.cat((goal_pose[:, :2] / spacing, goal_pose[:, 2:]), dim=1)

    def _run_backbone(self, batch: dict, context: torch.Tensor, modality_id: torch.Tensor,
                      spacing: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Plan (B, 8, 4) and distance (B, 1) in normalised units, and the normalised goal position (B, 2)."""
        if self.config.backbone == "edge":
            inputs = self._edge_inputs(batch, context, modality_id, spacing)
            plan, distance = self.model(inputs)
            return plan, distance, inputs.goal_pose[:, :2]
        batch_size, device = context.shape[0], context.device
        goal_pose = self._goal_pose(batch, batch_size, device, spacing)
        current = context[:, -1]
        goal_image = (_last_step(batch[schema.GOAL_IMAGE], 3) if schema.GOAL_IMAGE in batch
                      else torch.zeros_like(current))
        plan, distance = self.model(current, goal_image, goal_pose, self._prompts(batch, batch_size), modality_id)
        return plan, distance, goal_pose[:, :2]

    def _autocast(self, device: torch.device):
        """bf16 autocast on CUDA when config.dtype says so (lerobot-train sets it up itself in training)."""
        if self.config.dtype == "bfloat16" and device.type == "cuda":
            return torch.autocast("cuda", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _edge_inputs(self, batch: dict, context: torch.Tensor, modality_id: torch.Tensor,
                     spacing: torch.Tensor) -> EdgeInputs:
        edge = self.config.edge
        batch_size, steps = context.shape[:2]
        device = context.device
        current = context[:, -1]
        goal_pose = self._goal_pose(batch, batch_size, device, spacing)
        if schema.GOAL_IMAGE in batch:
            goal_image = _resize(_last_step(batch[schema.GOAL_IMAGE], 3), edge.image_size)
        else:
            goal_image = torch.zeros(batch_size, 3, edge.image_size, edge.image_size, device=device)
        if modality_uses(modality_id, "language").any():
            text = self.text_encoder(self._prompts(batch, batch_size)).to(device)
        else:
            text = torch.zeros(batch_size, self.text_encoder.dim, device=device)
        return EdgeInputs(
            context=_resize(context.flatten(0, 1), edge.image_size).view(batch_size, steps, 3, edge.image_size, edge.image_size),
            goal_pose=goal_pose,
            goal_image=goal_image,
            # No released source ships satellite tiles (DESIGN.md section 3): zeros, always masked.
            satellite=torch.zeros(batch_size, 6, edge.image_size, edge.image_size, device=device),
            film_image=_resize(current, edge.film_image_size),
            text_features=text,
            modality_id=modality_id,
        )

    def _spacing(self, batch: dict, batch_size: int, device) -> torch.Tensor:
        """(B, 1) metres per normalised waypoint unit."""
        return self._vector(batch, schema.WAYPOINT_SPACING, 1, batch_size, device,
                            default=self.config.default_waypoint_spacing)

    # --- training --------------------------------------------------------------------------------
    def forward(self, batch: dict, reduction: str = "mean") -> tuple[torch.Tensor, dict]:
        front = batch[schema.FRONT_IMAGE]
        context = front if front.ndim == 5 else front.unsqueeze(1).expand(-1, CONTEXT_FRAMES, -1, -1, -1)
        batch_size, device = context.shape[0], context.device
        label = batch[schema.ACTION].float().view(batch_size, schema.NUM_WAYPOINTS, schema.WAYPOINT_DIM)
        batch = dict(batch)
        if self.training and self.config.flip_probability > 0:
            context, label = self._flip(batch, context, label)
        goal_mask = self._goal_mask(batch, batch_size, device)
        object_goal = self._vector(batch, schema.OBJECT_GOAL, 1, batch_size, device).squeeze(1)
        goal_distance = self._vector(batch, schema.GOAL_DISTANCE, 1, batch_size, device, default=-1.0).squeeze(1)
        modality_id = sample_modality_ids(goal_mask, object_goal, self.config.modality_weights,
                                          self.config.object_goal_modality_weights)
        spacing = self._spacing(batch, batch_size, device)
        plan, distance, goal_position = self._run_backbone(batch, context, modality_id, spacing)

        label = torch.cat((label[..., :2] / spacing.unsqueeze(1), label[..., 2:]), dim=-1)
        terms = compute_loss_terms(plan, distance, label, goal_position, object_goal, goal_distance,
                                   modality_id, self.config.max_goal_distance)
        c = self.config
        if reduction == "none":
            loss = (c.action_loss_weight * terms.action + c.object_loss_weight * terms.object
                    + c.smooth_loss_weight * terms.smooth + c.distance_loss_weight * terms.distance)
        else:
            loss = (c.action_loss_weight * terms.action.mean()
                    + c.object_loss_weight * masked_mean(terms.object, terms.object_applies)
                    + c.smooth_loss_weight * terms.smooth.mean()
                    + c.distance_loss_weight * masked_mean(terms.distance, terms.distance_applies))
        logs = {
            "action_mse": terms.action.mean().item(),
            "object_loss": masked_mean(terms.object, terms.object_applies).item(),
            "smooth_loss": terms.smooth.mean().item(),
            "distance_loss": masked_mean(terms.distance, terms.distance_applies).item(),
            **per_modality_mse(terms.action.detach(), modality_id, self._logged_modalities),
        }
        return loss, logs

    def _flip(self, batch: dict, context: torch.Tensor, label: torch.Tensor):
        """Mirror a random subset of samples left-right: images, and y and sin of poses and plans."""
        flip = torch.rand(context.shape[0], device=context.device) < self.config.flip_probability
        if not flip.any():
            return context, label
        sign = torch.tensor([1.0, -1.0, 1.0, -1.0], device=context.device)
        context = torch.where(flip.view(-1, 1, 1, 1, 1), context.flip(-1), context)
        label = torch.where(flip.view(-1, 1, 1), label * sign, label)
        if schema.GOAL_IMAGE in batch:
            goal = batch[schema.GOAL_IMAGE]
            batch[schema.GOAL_IMAGE] = torch.where(flip.view(-1, *([1] * (goal.ndim - 1))), goal.flip(-1), goal)
        if schema.GOAL_POSE in batch:
            pose = batch[schema.GOAL_POSE]
            batch[schema.GOAL_POSE] = torch.where(flip.view(-1, *([1] * (pose.ndim - 1))), pose * sign, pose)
        return context, label

    # --- inference -------------------------------------------------------------------------------
    @torch.no_grad()
    def predict_plan(self, batch: dict, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Plan (B, 32) in metres and temporal distance (B, 1) for context frames (B, T, 3, H, W)."""
        batch_size, device = context.shape[0], context.device
        modality_id = inference_modality_ids(self._goal_mask(batch, batch_size, device),
                                             self.config.inference_modality)
        spacing = self._spacing(batch, batch_size, device)
        with self._autocast(device):
            plan, distance, _ = self._run_backbone(batch, context, modality_id, spacing)
        plan, distance = plan.float(), distance.float()
        metres = torch.cat((plan[..., :2] * spacing.unsqueeze(1), plan[..., 2:]), dim=-1)
        return metres.flatten(1), distance

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """(B, 1, 32): the plan as a one-step chunk."""
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        """One policy step: push the current frame into the context and return the plan (B, 32).

        At batch 1 in eval mode with `config.streaming_inference`, the step is streamed (each frame
        encoded once, masked branches skipped, unchanged goal encodings reused); otherwise the full
        forward runs on the stacked context. Both give the same plan.
        """
        front = batch[schema.FRONT_IMAGE]
        if (front.ndim == 4 and front.shape[0] == 1 and self.config.streaming_inference and not self.training
                and self.config.backbone == "edge"):
            return self._streaming_step(batch, front)
        if front.ndim == 5:  # the caller gives the whole context (e.g. a dataset sample)
            context = front
        else:
            if not self._context:  # the first step of an episode repeats its frame (reference 4.4)
                self._context.extend([front] * CONTEXT_FRAMES)
            else:
                self._context.append(front)
            context = torch.stack(list(self._context), dim=1)
        plan, _ = self.predict_plan(batch, context)
        return plan

    def _streaming_step(self, batch: dict, front: torch.Tensor) -> torch.Tensor:
        """`select_action` at batch 1 through `StreamingEdge`: (1, 32) plan in metres."""
        device = front.device
        modality_id = inference_modality_ids(self._goal_mask(batch, 1, device), self.config.inference_modality)
        spacing = self._spacing(batch, 1, device)
        goal_pose = goal_image = text = None
        if modality_uses(modality_id, "pose").item():
            pose = self._vector(batch, schema.GOAL_POSE, 4, 1, device)
            goal_pose = torch.cat((pose[:, :2] / spacing, pose[:, 2:]), dim=1)
        if modality_uses(modality_id, "image").item() and schema.GOAL_IMAGE in batch:
            goal_image = _last_step(batch[schema.GOAL_IMAGE], 3)
        if modality_uses(modality_id, "language").item():
            # Outside inference mode, so the per-prompt cache never holds inference tensors.
            text = self.text_encoder(self._prompts(batch, 1)).to(device)
        if self.config.inference_backend == "onnxruntime":
            if self._onnx is None:
                from lerobot_omnivla.policy.edge.onnx_streaming import OnnxStreaming

                self._onnx = OnnxStreaming(self)
            pose = self._vector(batch, schema.GOAL_POSE, 4, 1, device) if goal_pose is not None else None
            return self._onnx.step(front, int(modality_id.item()), spacing, pose, goal_image, text)
        plan, _ = self._stream.step(front, int(modality_id.item()), goal_pose=goal_pose, goal_image=goal_image,
                                    text_features=text)
        metres = torch.cat((plan[..., :2] * spacing.unsqueeze(1), plan[..., 2:]), dim=-1)
        return metres.flatten(1)
