"""Training losses of OmniVLA (reference 3.1, 3.8), shared by every backbone.

All positions are in normalised waypoint units (metres / observation.waypoint_spacing), as the
network predicts them. Each term is a per-sample vector so that `reduction="none"` works.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from lerobot_omnivla import schema
from lerobot_omnivla.policy.modality import modality_uses


@dataclass
class LossTerms:
    action: torch.Tensor  # (B,) waypoint MSE against the label plan
    object: torch.Tensor  # (B,) last waypoint vs the object position; 0 where it does not apply
    object_applies: torch.Tensor  # (B,) bool
    smooth: torch.Tensor  # (B,) mean squared difference of consecutive waypoints
    distance: torch.Tensor  # (B,) temporal-distance MSE; 0 where it does not apply
    distance_applies: torch.Tensor  # (B,) bool


def compute_loss_terms(
    plan: torch.Tensor,
    distance: torch.Tensor,
    label_plan: torch.Tensor,
    goal_position: torch.Tensor,
    object_goal: torch.Tensor,
    goal_distance: torch.Tensor,
    modality_id: torch.Tensor,
    max_goal_distance: float,
) -> LossTerms:
    """plan, label_plan: (B, 8, 4) normalised; distance: (B, 1); goal_position: (B, 2) normalised
    object/goal position; object_goal, goal_distance: (B,); modality_id: (B,) long."""
    action = ((plan - label_plan) ** 2).mean(dim=(1, 2))
    # The object-reaching loss pulls the last waypoint to the named object, on language samples of
    # object-goal frames only (the reference applies it to LeLaN's language batches).
    object_applies = (object_goal > 0.5) & modality_uses(modality_id, "language")
    object_error = ((plan[:, -1, :2] - goal_position) ** 2).mean(dim=1)
    object_term = torch.where(object_applies, object_error, torch.zeros_like(object_error))
    smooth = ((plan[:, 1:] - plan[:, :-1]) ** 2).mean(dim=(1, 2))
    # The distance head learns steps to an image goal (ViNT's localiser); a goal that is not a
    # future frame of the episode (goal_distance = -1, e.g. a negative) has the maximum distance.
    distance_applies = modality_uses(modality_id, "image")
    target = torch.where(goal_distance < 0, torch.full_like(goal_distance, max_goal_distance),
                         goal_distance.clamp(0.0, max_goal_distance))
    distance_error = (distance.squeeze(1) - target) ** 2
    distance_term = torch.where(distance_applies, distance_error, torch.zeros_like(distance_error))
    return LossTerms(action, object_term, object_applies, smooth, distance_term, distance_applies)


def masked_mean(values: torch.Tensor, applies: torch.Tensor) -> torch.Tensor:
    """Mean over the samples where `applies`; 0 (not NaN) when none does."""
    count = applies.sum()
    return (values * applies).sum() / count.clamp(min=1)


def per_modality_mse(action_error: torch.Tensor, modality_id: torch.Tensor, logged: list[str]) -> dict[str, float]:
    """Log entries `share_<modality>` and `mse_part_<modality>` for each of the `logged` modality names.

    share: the fraction of the batch drawn with that modality; mse_part: that modality's summed action
    error divided by the batch size, so the parts add up to `action_mse` and a modality's own MSE is
    mse_part / share (also over LeRobot's running averages). The key set never depends on the batch:
    LeRobot registers a meter per key and all-reduces the meters across ranks at each log step, so a
    key present on one rank and not on another would hang distributed training. `logged`: the
    modalities the run can draw (fixed by the config), present in this batch or not.
    """
    batch = action_error.shape[0]
    logs = {}
    for modality in (schema.MODALITY_BY_NAME[name] for name in logged):
        selected = modality_id == modality.id
        logs[f"share_{modality.name}"] = selected.sum().item() / batch
        logs[f"mse_part_{modality.name}"] = action_error[selected].sum().item() / batch
    return logs
