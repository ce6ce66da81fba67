"""The VLA's token sequence, its attention mask and its positions (reference 2.2, 2.3, 2.5).

Layout per sample (every block has a fixed length within a batch):

    [current image: N] [goal image: N] [goal pose: 1] [prompt: L, right-padded] [action slots: 32]

Keys a query may attend to (`True` = attend):

* current-image tokens: always; goal-image tokens iff the modality uses the goal image; the pose token
  iff it uses pose; prompt tokens where they are not padding (the prompt itself says
  `No language instruction` when language is not used, reference 2.5); action slots always.
* The prefix (everything before the slots) is causal, as the VLM was trained. The 32 action slots
  attend to the whole valid prefix and to each other (parallel decoding), and no prefix token attends
  to a slot.

A masked token is never a key, so its content cannot reach the action slots: masked modalities do not
change the output. Positions count the non-padding tokens before each token, so a prompt's right padding
(which depends on the other prompts of the batch) does not change positions either.
"""

from __future__ import annotations

import torch

from lerobot_omnivla import schema
from lerobot_omnivla.policy.modality import modality_uses

NUM_ACTION_SLOTS = schema.ACTION_DIM  # one slot per action number: 8 waypoints x (x, y, cos, sin)

PROMPT_TEMPLATE = "What action should the robot take to {instruction}?"


def prompt_text(instruction: str, uses_language: bool) -> str:
    """The prompt of one sample: the question around the instruction, or `No language instruction`."""
    if not uses_language or not instruction or instruction == schema.NO_LANGUAGE:
        return schema.NO_LANGUAGE
    return PROMPT_TEMPLATE.format(instruction=instruction.strip().rstrip("?."))


def key_mask(modality_id: torch.Tensor, image_tokens: int, prompt_mask: torch.Tensor) -> torch.Tensor:
    """(B, S) bool: which tokens may be attended to, for modality ids (B,) and the prompt's padding mask (B, L)."""
    batch = modality_id.shape[0]
    device = prompt_mask.device
    ones = lambda n: torch.ones(batch, n, dtype=torch.bool, device=device)  # noqa: E731
    uses_image = modality_uses(modality_id, "image").unsqueeze(1).expand(-1, image_tokens)
    uses_pose = modality_uses(modality_id, "pose").unsqueeze(1)
    return torch.cat((ones(image_tokens), uses_image, uses_pose, prompt_mask.bool(), ones(NUM_ACTION_SLOTS)), dim=1)


def attention_mask_4d(keys: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """(B, S) attendable keys -> (B, 1, S, S) additive mask (0 = attend, the dtype's minimum = blocked).

    Additive floats work with both the eager and the SDPA attention of `transformers`. Every query keeps
    at least one key (the first current-image token), so no softmax row is empty.
    """
    length = keys.shape[1]
    prefix = length - NUM_ACTION_SLOTS
    device = keys.device
    query = torch.arange(length, device=device).unsqueeze(1)
    key = torch.arange(length, device=device).unsqueeze(0)
    causal = key <= query
    slot_query = (query >= prefix).expand(length, length)
    allowed = (causal | slot_query).unsqueeze(0) & keys.unsqueeze(1)  # (B, S, S)
    mask = torch.zeros(allowed.shape, dtype=dtype, device=device)
    mask.masked_fill_(~allowed, torch.finfo(dtype).min)
    return mask.unsqueeze(1)


def position_ids(prompt_mask: torch.Tensor, image_tokens: int) -> torch.Tensor:
    """(B, S) positions: the count of non-padding tokens before each token (padding repeats its neighbour's)."""
    batch = prompt_mask.shape[0]
    not_padding = torch.cat(
        (torch.ones(batch, 2 * image_tokens + 1, dtype=torch.long, device=prompt_mask.device),
         prompt_mask.long(),
         torch.ones(batch, NUM_ACTION_SLOTS, dtype=torch.long, device=prompt_mask.device)),
        dim=1,
    )
    return (not_padding.cumsum(dim=1) - 1).clamp(min=0)
