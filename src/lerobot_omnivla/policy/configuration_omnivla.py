"""Configuration of the `omnivla` policy (registered with LeRobot as `--policy.type=omnivla`).

The defaults are the released OmniVLA-edge hyper-parameters (reference 1.1) and the edge training
recipe of the research code (reference 3.8). `--policy.edge.preset=small` gives a CPU-sized model of
the same structure.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig

from lerobot_omnivla import schema
from lerobot_omnivla.policy.vlm.config import VLMConfig

CONTEXT_FRAMES = 6  # 5 past frames + the current one, at the policy rate (reference 1.1)

# Architecture presets. Fields of EdgeConfig left at None are filled from the chosen preset.
EDGE_PRESETS: dict[str, dict] = {
    # The released OmniVLA-edge (NHirose/omnivla-edge): ~90.2 M parameters used in forward.
    "released": dict(
        vision_encoder="tf_efficientnet_b0",
        image_size=96,
        token_dim=1024,
        num_layers=4,
        num_heads=4,
        ff_factor=4,
        mlp_dims=(1024, 256, 128, 64, 32),
        film_image_size=224,
        film_channels=128,
        film_blocks=8,
        film_head_channels=(256, 512, 1024, 1024),
    ),
    # A CPU-sized model of the same structure, for experiments and the demo (~2.5 M parameters).
    "small": dict(
        vision_encoder="tf_mobilenetv3_small_minimal_100",
        image_size=64,
        token_dim=128,
        num_layers=2,
        num_heads=4,
        ff_factor=2,
        mlp_dims=(128, 64, 32),
        film_image_size=64,
        film_channels=32,
        film_blocks=2,
        film_head_channels=(64, 64),
    ),
}


@dataclass
class EdgeConfig:
    """OmniVLA-edge (ViNT-style) backbone. None means: take the value of `preset`."""

    preset: str = "released"
    vision_encoder: str | None = None  # a timm model name (TF "same" padding for the released one)
    image_size: int | None = None  # context frames, goal image and satellite tiles, pixels (square)
    token_dim: int | None = None  # width of every token of the transformer
    num_layers: int | None = None
    num_heads: int | None = None
    ff_factor: int | None = None  # feed-forward width = ff_factor * token_dim
    mlp_dims: tuple[int, ...] | None = None  # MLP after the masked mean; last entry feeds the heads
    film_image_size: int | None = None  # current frame fed to the FiLM language branch (square)
    film_channels: int | None = None
    film_blocks: int | None = None
    film_head_channels: tuple[int, ...] | None = None  # stride-2 conv stack after the FiLM blocks
    encoder_dropout: float = 0.2  # dropout after the image towers' pooling (EfficientNet's 0.2)
    drop_path_rate: float = 0.2  # EfficientNet drop-connect
    transformer_dropout: float = 0.1
    # CLIP text tower (frozen): a Hub id or a local folder with its config and tokenizer.
    text_encoder: str = "openai/clip-vit-base-patch32"
    max_text_tokens: int = 77

    def __post_init__(self):
        if self.preset not in EDGE_PRESETS:
            raise ValueError(f"policy.edge.preset={self.preset!r}; expected one of {sorted(EDGE_PRESETS)}")
        for name, value in EDGE_PRESETS[self.preset].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        self.mlp_dims = tuple(self.mlp_dims)
        self.film_head_channels = tuple(self.film_head_channels)
        if self.token_dim % self.num_heads:
            raise ValueError(f"policy.edge.token_dim={self.token_dim} must be divisible by num_heads={self.num_heads}")


BACKBONES = ("edge", "vlm")

# Modality dropout in training (reference 3.4, 3.8): each sample draws a modality id among those its
# observation.goal_mask allows, with these weights (renormalised over the allowed ids). Frames whose
# goal is a named object (observation.object_goal = 1, i.e. LeLaN) use their own table.
DEFAULT_MODALITY_WEIGHTS = {m.name: 1.0 for m in schema.MODALITIES}
# LeLaN: language with p = 0.8 + 0.2/21, split 0.75 / 0.25 between language and language+pose;
# the rest image goals (reference 3.4).
OBJECT_GOAL_MODALITY_WEIGHTS = {"image": 0.1905, "language": 0.6071, "language+pose": 0.2024}


@PreTrainedConfig.register_subclass("omnivla")
@dataclass
class OmniVLAConfig(PreTrainedConfig):
    """OmniVLA: an omni-modal goal-conditioned navigation policy.

    Inputs (DESIGN.md section 3): the front camera with `CONTEXT_FRAMES` frames of context, and the
    goal as any mix of a 2D pose, a goal image and a language instruction (`task`), selected by a
    modality id. Output: an 8-waypoint plan (x, y, cos, sin per waypoint, metres, robot frame).
    """

    backbone: str = "edge"  # "edge" (OmniVLA-edge) or "vlm" (a vision-language model, policy/vlm/)
    edge: EdgeConfig = field(default_factory=EdgeConfig)
    vlm: VLMConfig = field(default_factory=VLMConfig)
    # Compute precision on CUDA: "bfloat16" runs the forward under bf16 autocast (lerobot-train reads this
    # field to set Accelerate's mixed precision; inference autocasts itself). Weights stay float32.
    dtype: str = "float32"
    # ImageNet EfficientNet through timm and CLIP from the Hub; the released model and LeRobot
    # checkpoints carry their own weights, so loading a checkpoint never downloads these.
    pretrained_backbones: bool = True

    n_obs_steps: int = CONTEXT_FRAMES

    # Goal modalities.
    modality_weights: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_MODALITY_WEIGHTS))
    object_goal_modality_weights: dict[str, float] = field(
        default_factory=lambda: dict(OBJECT_GOAL_MODALITY_WEIGHTS)
    )
    # At inference the modality follows from observation.goal_mask; this name forces one.
    inference_modality: str | None = None
    # At batch 1, select_action encodes each new frame once and reuses the tokens and the goal
    # encodings that stay the same (policy/edge/streaming.py); false: the full forward every step.
    streaming_inference: bool = True
    # Who runs those streaming steps (edge backbone): "torch", or "onnxruntime" (the exported step,
    # policy/edge/onnx_streaming.py; the fastest on a CPU, needs the [export] extra).
    inference_backend: str = "torch"

    # Losses (reference 3.8: 0.5*1e-2*L_dist + 0.5*L_action + 0.05*L_obj + 0.05*L_smooth).
    action_loss_weight: float = 0.5
    distance_loss_weight: float = 0.005
    object_loss_weight: float = 0.05
    smooth_loss_weight: float = 0.05
    max_goal_distance: float = 20.0  # steps; distance targets are clipped to [0, this]; -1 -> this
    # Horizontal flip augmentation in training (reference 3.5): images mirrored, y and sin negated.
    flip_probability: float = 0.5

    # Metres per normalised waypoint unit when a batch has no observation.waypoint_spacing (the
    # reference's deployment value).
    default_waypoint_spacing: float = 0.1

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            # The policy normalises images (ImageNet statistics) and positions (by the waypoint
            # spacing) itself; masks and ids must reach it untouched.
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 1e-2
    optimizer_grad_clip_norm: float = 10.0

    def __post_init__(self):
        super().__post_init__()
        if self.backbone not in BACKBONES:
            raise ValueError(f"policy.backbone={self.backbone!r}; expected one of {list(BACKBONES)}")
        if self.dtype not in ("float32", "bfloat16"):
            raise ValueError(f"policy.dtype={self.dtype!r}; expected 'float32' or 'bfloat16'")
        if self.inference_backend not in ("torch", "onnxruntime"):
            raise ValueError(f"policy.inference_backend={self.inference_backend!r}; expected 'torch' or 'onnxruntime'")
        if self.inference_backend == "onnxruntime" and self.backbone != "edge":
            raise ValueError("policy.inference_backend=onnxruntime exists for the edge backbone only")
        if isinstance(self.edge, dict):
            self.edge = EdgeConfig(**self.edge)
        if isinstance(self.vlm, dict):
            self.vlm = VLMConfig(**self.vlm)
        for table_name in ("modality_weights", "object_goal_modality_weights"):
            for name in getattr(self, table_name):
                if name not in schema.MODALITY_BY_NAME:
                    raise ValueError(
                        f"policy.{table_name} names {name!r}; expected modality names {list(schema.MODALITY_BY_NAME)}"
                    )
        if self.inference_modality is not None and self.inference_modality not in schema.MODALITY_BY_NAME:
            raise ValueError(
                f"policy.inference_modality={self.inference_modality!r}; expected one of {list(schema.MODALITY_BY_NAME)}"
            )

    # --- LeRobot hooks ---------------------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> list[int] | None:
        if self.backbone == "vlm":
            return None  # the VLA sees the current frame only (reference 2.2): no time axis
        # LeRobot applies this to every observation.* key: the front camera gets its context frames;
        # the other keys arrive with the same time axis and the policy reads their last step.
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> None:
        return None  # `action` already holds the whole 8-waypoint plan of its frame

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self):
        return None  # constant learning rate (reference 3.6 decays only after 100k steps)

    def validate_features(self) -> None:
        if self.input_features and schema.FRONT_IMAGE not in self.input_features:
            raise ValueError(
                f"omnivla needs the camera feature {schema.FRONT_IMAGE!r}; got {sorted(self.input_features)}"
            )
        action = self.output_features.get(schema.ACTION) if self.output_features else None
        if action is not None and tuple(action.shape) != (schema.ACTION_DIM,):
            raise ValueError(
                f"omnivla predicts the 8-waypoint plan: feature 'action' must have shape ({schema.ACTION_DIM},), "
                f"got {tuple(action.shape)}"
            )
        for key, feature in (self.input_features or {}).items():
            if feature.type not in (FeatureType.VISUAL, FeatureType.STATE, FeatureType.ENV):
                raise ValueError(f"unexpected input feature {key!r} of type {feature.type}")
