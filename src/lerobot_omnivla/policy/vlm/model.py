"""OmniVLA on a vision-language backbone: images, goal pose and prompt in, 8-waypoint plan out (reference 2).

`OmniVLAVLM.forward` takes the current frame and the goal image as RGB in [0, 1] (B, 3, H, W), the goal
pose in normalised units (B, 4: x/s, y/s, cos, sin, robot frame), the instruction strings and the modality
ids (B,), and returns the plan (B, 8, 4) in normalised waypoint units and a temporal distance (B, 1).
The sequence and its attention mask are built in `sequence.py`; the heads are in `head.py`.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from lerobot_omnivla.policy.modality import modality_uses
from lerobot_omnivla.policy.vlm import sequence
from lerobot_omnivla.policy.vlm.config import VLMConfig
from lerobot_omnivla.policy.vlm.head import ActionHead, DistanceHead
from lerobot_omnivla.policy.vlm.loading import load_vlm, save_vlm_files

# Names of the modules trained in full next to LoRA adapters (PEFT `modules_to_save`).
NEW_MODULES = ("pose_projector", "action_head", "distance_head")
# The text model's linear layers, as a regular expression over module names (PEFT `target_modules`).
LORA_TARGETS = r".*text_model\.layers\.\d+\.(self_attn\.(q_proj|k_proj|v_proj|o_proj)|mlp\.(gate_proj|up_proj|down_proj))"


def resize_with_pad(images: torch.Tensor, size: int) -> torch.Tensor:
    """(N, 3, H, W) -> (N, 3, size, size): keep the aspect ratio, pad the left and top with zeros."""
    height, width = images.shape[-2:]
    if height == width == size:
        return images
    ratio = max(height, width) / size
    new_h, new_w = max(1, round(height / ratio)), max(1, round(width / ratio))
    resized = F.interpolate(images, size=(new_h, new_w), mode="bilinear", align_corners=False, antialias=True)
    return F.pad(resized, (size - new_w, 0, size - new_h, 0))


class OmniVLAVLM(nn.Module):
    """The VLA: a SmolVLM-family model, a goal-pose projector, 32 parallel action slots and the heads."""

    def __init__(self, config: VLMConfig, source: str, pretrained: bool):
        super().__init__()
        self.config = config
        self.vlm, self.tokenizer = load_vlm(source, pretrained, config.num_vlm_layers)
        vlm_config = self.vlm.config
        width = vlm_config.text_config.hidden_size
        vision = vlm_config.vision_config
        self.image_size = config.image_size or vision.image_size
        patches = (self.image_size // vision.patch_size) ** 2
        self.image_tokens = patches // (vlm_config.scale_factor ** 2)
        # Goal pose -> one token (the reference's ProprioProjector: Linear, GELU, Linear).
        self.pose_projector = nn.Sequential(nn.Linear(4, width), nn.GELU(), nn.Linear(width, width))
        self.action_head = ActionHead(width, config.head_hidden_dim or width)
        self.distance_head = DistanceHead(width)
        if config.freeze_vision_encoder:
            self.vlm.vision_model.requires_grad_(False)

    @property
    def width(self) -> int:
        return self.vlm.config.text_config.hidden_size

    def train(self, mode: bool = True):
        super().train(mode)
        if self.config.freeze_vision_encoder:
            self.vlm.vision_model.eval()
        return self

    def save_files(self, folder: Path) -> None:
        save_vlm_files(self.vlm, self.tokenizer, folder)

    # --- encoders ---------------------------------------------------------------------------------
    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) RGB in [0, 1] -> (N, image_tokens, D): vision tower then connector.

        SigLIP takes [-1, 1] (mean 0.5, std 0.5, as SmolVLA feeds it). The vision tower is called directly
        (not `get_image_features`, which drops all-zero images: a black goal frame would lose its tokens).
        """
        pixels = resize_with_pad(images.float(), self.image_size) * 2.0 - 1.0
        tower = self.vlm.vision_model
        hidden = tower(pixel_values=pixels.to(tower.embeddings.patch_embedding.weight.dtype)).last_hidden_state
        return self.vlm.connector(hidden)

    def tokenize(self, prompts: list[str], device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """Prompt strings -> token ids (B, L) and padding mask (B, L), right-padded."""
        tokens = self.tokenizer(prompts, padding="longest", padding_side="right", truncation=True,
                                max_length=self.config.max_prompt_tokens, return_tensors="pt")
        return tokens["input_ids"].to(device), tokens["attention_mask"].to(device)

    # --- forward ----------------------------------------------------------------------------------
    def forward(self, current: torch.Tensor, goal_image: torch.Tensor, goal_pose: torch.Tensor,
                instructions: list[str], modality_id: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        batch = current.shape[0]
        device = current.device
        images = self.encode_images(torch.cat((current, goal_image), dim=0))
        current_tokens, goal_tokens = images[:batch], images[batch:]
        pose_token = self.pose_projector(goal_pose.to(current_tokens.dtype)).unsqueeze(1)
        uses_language = modality_uses(modality_id, "language").tolist()
        prompts = [sequence.prompt_text(text, uses) for text, uses in zip(instructions, uses_language, strict=True)]
        prompt_ids, prompt_mask = self.tokenize(prompts, device)
        text_model = self.vlm.text_model
        prompt_tokens = text_model.get_input_embeddings()(prompt_ids)
        # The slots' input embeddings are zero: only their positions distinguish them (parallel decoding).
        slots = torch.zeros(batch, sequence.NUM_ACTION_SLOTS, self.width, device=device, dtype=prompt_tokens.dtype)
        dtype = prompt_tokens.dtype
        embeds = torch.cat([t.to(dtype) for t in (current_tokens, goal_tokens, pose_token, prompt_tokens, slots)], 1)

        keys = sequence.key_mask(modality_id, self.image_tokens, prompt_mask)
        mask_dtype = torch.get_autocast_dtype(device.type) if torch.is_autocast_enabled(device.type) else embeds.dtype
        mask = sequence.attention_mask_4d(keys, mask_dtype)
        positions = sequence.position_ids(prompt_mask, self.image_tokens)
        hidden = text_model(inputs_embeds=embeds, attention_mask=mask, position_ids=positions,
                            use_cache=False).last_hidden_state
        slot_states = hidden[:, -sequence.NUM_ACTION_SLOTS:]
        plan = self.action_head(slot_states, modality_id)
        return plan.float(), self.distance_head(slot_states).float()
