"""`--policy.vlm.*`: the vision-language backbone of `--policy.backbone=vlm` (reference section 2)."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_VLM = "HuggingFaceTB/SmolVLM2-500M-Video-Instruct"  # SmolVLA's backbone


@dataclass
class VLMConfig:
    """Which VLM and how much of it. Images are square, pixels; widths come from the VLM's config."""

    # A Hub id or a local folder holding config.json and the tokenizer files (and model.safetensors when
    # load_vlm_weights). Any image-text-to-text model of the SmolVLM / Idefics3 family: it must have a
    # vision_model, a connector (pixel shuffle + projection) and a Llama-style text_model.
    model_name: str = DEFAULT_VLM
    # true: the VLM's pretrained weights; false: built from its config with random weights. Loading a
    # policy checkpoint never reads either (every weight is in model.safetensors).
    load_vlm_weights: bool = True
    # Keep the first N decoder layers of the text model (SmolVLA keeps 16 of SmolVLM2's 32); <= 0: all.
    num_vlm_layers: int = 16
    # Side of the square image fed to the vision tower; None: the tower's own (512 for SmolVLM2).
    # Frames are resized keeping their aspect ratio and zero-padded (SmolVLA's convention).
    image_size: int | None = None
    # Prompt tokens beyond this are cut (the prompt template is in vlm/prompt.py).
    max_prompt_tokens: int = 48
    # Width of the action head's MLP; None: the text model's hidden size (the reference uses the LLM width).
    head_hidden_dim: int | None = None
    # Keep the vision tower frozen (in eval mode, no gradients).
    freeze_vision_encoder: bool = False

    def __post_init__(self):
        if self.max_prompt_tokens < 4:
            raise ValueError(f"policy.vlm.max_prompt_tokens={self.max_prompt_tokens}: expected at least 4")
        if self.image_size is not None and self.image_size <= 0:
            raise ValueError(f"policy.vlm.image_size={self.image_size}: expected a positive number of pixels")
