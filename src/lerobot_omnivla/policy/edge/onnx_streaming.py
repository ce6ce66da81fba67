"""Streaming steps through onnxruntime: `--policy.inference_backend=onnxruntime` for a robot's CPU.

The same step as `StreamingEdge`, run as the graph `omnivla-export-onnx --modality` writes
(`EdgeStep`: only that modality's branches; the previous frames' tokens as an explicit cache). One
graph per modality id is exported on its first use into a temporary folder (a few seconds for the
released model) and re-exported when a weight of the model changes (tensor version counters), so the
plan always comes from the current weights. onnxruntime ran this step 2.3-12x faster than the
released model's full forward on the 2-core development box (README, figures), against 2-5x for
PyTorch streaming: it fuses the towers' small ops that dominate at batch 1.

Needs the `onnxruntime` and `onnx` packages (`pip install lerobot_policy_omnivla[export]`).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from lerobot_omnivla.policy.configuration_omnivla import CONTEXT_FRAMES
from lerobot_omnivla.policy.edge.image_tower import IMAGENET_MEAN
from lerobot_omnivla.policy.edge.weight_versions import state_versions


def _resized(images: torch.Tensor, size: int) -> np.ndarray:
    """(1, 3, H, W) RGB in [0, 1] -> (1, 3, size, size) float32, antialiased as `resize_normalize`."""
    if images.shape[-2:] != (size, size):
        images = F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    return images.detach().float().cpu().numpy()


class OnnxStreaming:
    """Batch-1 streaming steps of an edge `OmniVLAPolicy` under onnxruntime (CPU execution provider)."""

    def __init__(self, policy, threads: int | None = None):
        try:
            import onnx  # noqa: F401  (the exporter needs it)
            import onnxruntime  # noqa: F401
        except ImportError as error:
            raise ImportError("--policy.inference_backend=onnxruntime needs onnx and onnxruntime: "
                              "pip install 'lerobot_policy_omnivla[export]'") from error
        self.policy = policy
        self.threads = threads or torch.get_num_threads()
        self._folder = tempfile.TemporaryDirectory(prefix="omnivla_onnx_")
        self._sessions: dict[int, tuple] = {}  # modality id -> (session, input names)
        self._versions: tuple | None = None
        self.reset()

    def __getstate__(self) -> dict:
        # onnxruntime sessions and the temporary folder are not copyable: a copy exports again on first use.
        return {k: v for k, v in self.__dict__.items() if k not in ("_folder", "_sessions", "_versions")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._folder = tempfile.TemporaryDirectory(prefix="omnivla_onnx_")
        self._sessions, self._versions = {}, None

    def reset(self) -> None:
        """Start a new episode: the first frame fills the whole context again."""
        self._cache: np.ndarray | None = None

    def _session(self, modality_id: int):
        from lerobot_omnivla.export_onnx import export_step, onnx_session

        versions = state_versions(self.policy.model)
        if versions != self._versions:
            self._sessions.clear()
            self._versions = versions
        if modality_id not in self._sessions:
            path = Path(self._folder.name) / f"step_modality_{modality_id}.onnx"
            names = export_step(self.policy, path, modality_id)
            self._sessions[modality_id] = (onnx_session(path, threads=self.threads, spinning=False), names)
        return self._sessions[modality_id]

    def step(self, frame: torch.Tensor, modality_id: int, spacing: torch.Tensor, goal_pose: torch.Tensor | None,
             goal_image: torch.Tensor | None, text_features: torch.Tensor | None) -> torch.Tensor:
        """One step -> (1, 32) plan in metres (x, y, cos, sin per waypoint, robot frame).

        frame, goal_image: (1, 3, H, W) RGB in [0, 1], any size; spacing: (1, 1) metres per unit;
        goal_pose: (1, 4) x, y [m], cos, sin; text_features: (1, text_dim) CLIP features.
        """
        session, names = self._session(modality_id)
        edge = self.policy.config.edge
        d = edge.token_dim
        values = {
            "frame": _resized(frame, edge.image_size),
            "frame_cache": (self._cache if self._cache is not None
                            else np.zeros((1, CONTEXT_FRAMES - 1, d), np.float32)),
            "cache_valid": np.array([0.0 if self._cache is None else 1.0], np.float32),
            "waypoint_spacing": spacing.detach().float().cpu().numpy().reshape(1, 1),
        }
        if "goal_pose" in names:
            values["goal_pose"] = goal_pose.detach().float().cpu().numpy()
        # A missing goal image or satellite tile is zero after ImageNet normalisation (as in StreamingEdge):
        # the graph normalises its inputs, so it gets the ImageNet mean colour.
        mean = np.asarray(IMAGENET_MEAN, np.float32).reshape(1, 3, 1, 1)
        blank = np.broadcast_to(mean, (1, 3, edge.image_size, edge.image_size))
        if "goal_image" in names:
            values["goal_image"] = (_resized(goal_image, edge.image_size) if goal_image is not None
                                    else np.ascontiguousarray(blank))
        if "film_image" in names:
            values["film_image"] = _resized(frame, edge.film_image_size)
            values["text_features"] = text_features.detach().float().cpu().numpy()
        if "satellite" in names:
            values["satellite"] = np.ascontiguousarray(np.concatenate((blank, blank), axis=1))
        plan, _, self._cache = session.run(None, {n: values[n] for n in names})
        return torch.from_numpy(plan).to(frame.device)
