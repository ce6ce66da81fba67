"""OmniVLA-edge: the ViNT-style omni-modal network (reference section 1).

Ten tokens go through a pre-norm transformer: six context frames (oldest first, current last), then
one token per goal modality: 2D goal pose, satellite tiles, goal image (fused early with the current
frame), language (FiLM on the current frame). Masked goal tokens are removed with the key-padding
mask and the masked mean, so they have no effect on the output. The modality id is appended to the
pooled feature as a raw number (the released model's convention), then an MLP and two heads:
waypoints (cumulative x, y; unit cos, sin) in normalised units, and the temporal distance to the goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from lerobot_omnivla import schema
from lerobot_omnivla.policy.configuration_omnivla import CONTEXT_FRAMES, EdgeConfig
from lerobot_omnivla.policy.edge.film import FiLMNetwork
from lerobot_omnivla.policy.edge.image_tower import ImageTower

NUM_TOKENS = CONTEXT_FRAMES + 4
# The goal tokens follow the context tokens in this order (reference 1.4: pose, satellite, image, language).
GOAL_TOKEN_ORDER = ("pose", "satellite", "image", "language")
GOAL_TOKEN_INDEX = {name: CONTEXT_FRAMES + i for i, name in enumerate(GOAL_TOKEN_ORDER)}


def token_padding_table() -> torch.Tensor:
    """(9, 10) bool: True where modality id `row` masks token `column` (reference 1.5)."""
    table = torch.zeros(schema.NUM_MODALITIES, NUM_TOKENS, dtype=torch.bool)
    for modality in schema.MODALITIES:
        for name, used in zip(schema.GOAL_MODALITIES, modality.uses, strict=True):
            table[modality.id, GOAL_TOKEN_INDEX[name]] = not used
    return table


def sinusoidal_positions(length: int, dim: int) -> torch.Tensor:
    """(1, length, dim) standard sin/cos positional encoding with base 10000."""
    position = torch.arange(length, dtype=torch.float32).unsqueeze(1)
    frequency = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    encoding = torch.zeros(length, dim)
    encoding[:, 0::2] = torch.sin(position * frequency)
    encoding[:, 1::2] = torch.cos(position * frequency)
    return encoding.unsqueeze(0)


@dataclass
class EdgeInputs:
    """Model-ready tensors. Images are ImageNet-normalised; positions are in normalised units."""

    context: torch.Tensor  # (B, 6, 3, S, S) oldest first, current last
    goal_pose: torch.Tensor  # (B, 4) x/spacing, y/spacing, cos, sin
    goal_image: torch.Tensor  # (B, 3, S, S)
    satellite: torch.Tensor  # (B, 6, S, S) current and goal satellite tiles
    film_image: torch.Tensor  # (B, 3, F, F) current frame for the language branch
    text_features: torch.Tensor  # (B, text_dim)
    modality_id: torch.Tensor  # (B,) long, 0..8


class OmniVLAEdge(nn.Module):
    def __init__(self, config: EdgeConfig, text_dim: int, pretrained: bool):
        super().__init__()
        d = config.token_dim

        def tower(in_channels: int) -> ImageTower:
            return ImageTower(config.vision_encoder, in_channels, d, pretrained, config.encoder_dropout,
                              config.drop_path_rate)

        self.obs_encoder = tower(3)
        self.goal_image_encoder = tower(6)  # cat(current frame, goal image)
        self.satellite_encoder = tower(9)  # cat(current tile, goal tile, current frame)
        self.goal_pose_encoder = nn.Linear(4, d)
        self.film = FiLMNetwork(text_dim, config.film_channels, config.film_blocks, config.film_head_channels,
                                config.film_image_size)
        self.language_projection = nn.Linear(self.film.out_features, d)

        self.register_buffer("positional_encoding", sinusoidal_positions(NUM_TOKENS, d))
        layer = nn.TransformerEncoderLayer(d, config.num_heads, dim_feedforward=config.ff_factor * d,
                                           dropout=config.transformer_dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, config.num_layers, enable_nested_tensor=False)
        dims = (d + 1, *config.mlp_dims)  # +1: the raw modality id
        self.mlp = nn.Sequential(*(m for i in range(len(dims) - 1) for m in (nn.Linear(dims[i], dims[i + 1]), nn.ReLU())))
        self.action_head = nn.Linear(dims[-1], schema.ACTION_DIM)
        self.distance_head = nn.Linear(dims[-1], 1)
        # Not a parameter or a persistent buffer: the table is a fixed fact of the modality ids.
        self.register_buffer("token_padding", token_padding_table(), persistent=False)

    # --- token builders, one per input; a masked modality's builder need not run ---------------
    def encode_context(self, context: torch.Tensor) -> torch.Tensor:
        """(B, T, 3, S, S) -> (B, T, d), each frame encoded on its own."""
        batch, steps = context.shape[:2]
        return self.obs_encoder(context.flatten(0, 1)).view(batch, steps, -1)

    # `tower` / `film` arguments: a stand-in for the module (the folded inference copies of streaming).
    def encode_goal_image(self, current: torch.Tensor, goal_image: torch.Tensor, tower=None) -> torch.Tensor:
        """Early fusion (reference 1.3): the 6-channel tower sees cat(current frame, goal image)."""
        return (tower or self.goal_image_encoder)(torch.cat((current, goal_image), dim=1))

    def encode_satellite(self, current: torch.Tensor, satellite: torch.Tensor, tower=None) -> torch.Tensor:
        """The 9-channel tower sees cat(current tile, goal tile, current frame) (reference 1.2)."""
        return (tower or self.satellite_encoder)(torch.cat((satellite, current), dim=1))

    def encode_language(self, film_image: torch.Tensor, text_features: torch.Tensor | None = None,
                        film_params: torch.Tensor | None = None, film=None) -> torch.Tensor:
        """FiLM on the current frame, conditioned by the text features or by `film.condition(text)`."""
        return self.language_projection((film or self.film)(film_image, text_features, params=film_params))

    def encode_goal_pose(self, goal_pose: torch.Tensor) -> torch.Tensor:
        return self.goal_pose_encoder(goal_pose)

    def decode(self, context_tokens: torch.Tensor, goal_tokens: dict[str, torch.Tensor | None],
               modality_id: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Transformer, masked mean, MLP and heads, with the key-padding mask of each sample's modality.

        `goal_tokens` maps each goal modality to its (B, d) token, or None where no sample of the
        batch uses it (a zero token is put in its place; it is masked for every sample anyway).
        Returns the plan (B, 8, 4) in normalised units and the distance (B, 1).
        """
        zeros = context_tokens.new_zeros(context_tokens.shape[0], context_tokens.shape[2])
        ordered = [goal_tokens.get(name) for name in GOAL_TOKEN_ORDER]
        goal = torch.stack([zeros if t is None else t for t in ordered], dim=1)
        tokens = torch.cat((context_tokens, goal), dim=1) + self.positional_encoding
        padding = self.token_padding[modality_id]
        encoded = self.transformer(tokens, src_key_padding_mask=padding)
        keep = (~padding).unsqueeze(-1).to(encoded.dtype)
        pooled = (encoded * keep).sum(dim=1) / keep.sum(dim=1)
        return self.heads(pooled, modality_id)

    def decode_used(self, context_tokens: torch.Tensor, goal_tokens: dict[str, torch.Tensor],
                    modality_id: torch.Tensor, transformer=None) -> tuple[torch.Tensor, torch.Tensor]:
        """`decode` for a batch whose samples share one modality, fed only the tokens it uses.

        `goal_tokens` holds exactly the (B, d) tokens of that modality. Leaving a masked token out of
        the sequence equals key-padding it: it would get zero attention weight everywhere and its own
        output is excluded from the masked mean. Each token keeps its positional encoding.
        `transformer`: a callable standing in for `self.transformer` (the packed batch-1 CPU stack).
        """
        steps = context_tokens.shape[1]
        names = [name for name in GOAL_TOKEN_ORDER if name in goal_tokens]
        index = list(range(steps)) + [GOAL_TOKEN_INDEX[name] for name in names]
        goal = [goal_tokens[name].unsqueeze(1) for name in names]
        tokens = torch.cat((context_tokens, *goal), dim=1) + self.positional_encoding[:, index]
        pooled = (transformer or self.transformer)(tokens).mean(dim=1)
        return self.heads(pooled, modality_id)

    def heads(self, pooled: torch.Tensor, modality_id: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, d) pooled feature -> plan (B, 8, 4) in normalised units and distance (B, 1).

        The modality id enters the MLP as a raw number (0..8), as in the released model.
        """
        features = self.mlp(torch.cat((pooled, modality_id.to(pooled.dtype).unsqueeze(1)), dim=1))
        raw = self.action_head(features).view(-1, schema.NUM_WAYPOINTS, schema.WAYPOINT_DIM)
        return postprocess_waypoints(raw), self.distance_head(features)

    def forward(self, inputs: EdgeInputs, all_branches: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the branches that some sample of the batch uses (or all: the released model's way), then `decode`."""
        uses = torch.tensor([m.uses for m in schema.MODALITIES], device=inputs.modality_id.device)[inputs.modality_id]
        used = dict(zip(schema.GOAL_MODALITIES, uses.any(dim=0).tolist(), strict=True))
        if all_branches:
            used = dict.fromkeys(used, True)
        current = inputs.context[:, -1]
        goal_tokens = {
            "pose": self.encode_goal_pose(inputs.goal_pose) if used["pose"] else None,
            "image": self.encode_goal_image(current, inputs.goal_image) if used["image"] else None,
            "satellite": self.encode_satellite(current, inputs.satellite) if used["satellite"] else None,
            "language": self.encode_language(inputs.film_image, inputs.text_features) if used["language"] else None,
        }
        return self.decode(self.encode_context(inputs.context), goal_tokens, inputs.modality_id)


def postprocess_waypoints(raw: torch.Tensor) -> torch.Tensor:
    """(B, 8, 4) network output -> plan: x, y accumulated over the steps; (cos, sin) of unit norm."""
    positions = torch.cumsum(raw[..., :2], dim=1)
    heading = nn.functional.normalize(raw[..., 2:], dim=-1)
    return torch.cat((positions, heading), dim=-1)
