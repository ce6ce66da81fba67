"""`omnivla-export-onnx`: onnxruntime (CPU) reproduces the PyTorch streaming plan, cache threaded through.

Small preset (export and runtime work the same for the released one; the benchmark exports that).
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch

from lerobot_omnivla import export_onnx, schema
from lerobot_omnivla.policy.configuration_omnivla import CONTEXT_FRAMES
from lerobot_omnivla.policy.edge.image_tower import IMAGENET_MEAN
from lerobot_omnivla.policy.edge.streaming import step_input_names
from tests.policy_helpers import make_policy, tiny_clip
from tests.test_streaming import episode


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("onnx")
    torch.manual_seed(1)
    policy = make_policy(tiny_clip(tmp / "clip")).eval()
    policy.save_pretrained(tmp / "policy")
    return {"tmp": tmp, "policy": policy, "folder": tmp / "policy"}


def feed(policy, observation: dict, cache: np.ndarray, valid: bool, names: list[str], modality_id: int) -> dict:
    """The graph's inputs for one observation (frames are already at the model size here)."""
    edge = policy.config.edge
    frame = observation[schema.FRONT_IMAGE]
    assert frame.shape[-1] == edge.image_size == edge.film_image_size  # so no resize is involved
    values = {
        "frame": frame,
        "frame_cache": torch.from_numpy(cache),
        "cache_valid": torch.tensor([float(valid)]),
        "waypoint_spacing": observation[schema.WAYPOINT_SPACING],
        "goal_pose": observation[schema.GOAL_POSE],
        "goal_image": observation[schema.GOAL_IMAGE],
        "film_image": frame,
        "text_features": policy.text_encoder(observation[schema.TASK]),
        # The ImageNet mean colour normalises to zeros: the policy's "no tile" input.
        "satellite": torch.tensor(IMAGENET_MEAN * 2).view(1, 6, 1, 1).expand(1, 6, edge.image_size, edge.image_size),
        "modality_id": torch.tensor([modality_id]),
    }
    return {name: values[name].contiguous().numpy() for name in names}


def run_episode(session, policy, modality: str, steps: int) -> float:
    """Max abs plan difference between onnxruntime and `select_action` (streaming) over an episode."""
    policy = copy.deepcopy(policy)
    policy.config.inference_modality = modality
    modality_id = schema.MODALITY_BY_NAME[modality].id
    names = [i.name for i in session.get_inputs()]
    cache = np.zeros((1, CONTEXT_FRAMES - 1, policy.config.edge.token_dim), dtype=np.float32)
    policy.reset()
    worst = 0.0
    for step, (_, observation) in enumerate(episode(seed=modality_id)):
        if step == steps:
            break
        expected = policy.select_action(observation)
        plan, _, cache = session.run(None, feed(policy, observation, cache, step > 0, names, modality_id))
        worst = max(worst, float((torch.from_numpy(plan) - expected).abs().max()))
    return worst


def test_the_cli_writes_a_graph_for_one_modality_that_matches_pytorch(saved, capsys):
    output = saved["tmp"] / "language_pose.onnx"
    code = export_onnx.main(["--policy.path", str(saved["folder"]), "--output", str(output),
                             "--modality", "language+pose"])
    printed = capsys.readouterr().out
    assert code == 0 and "onnxruntime vs PyTorch" in printed
    sidecar = json.loads(output.with_suffix(".json").read_text())
    assert list(sidecar["inputs"]) == ["frame", "frame_cache", "cache_valid", "waypoint_spacing", "goal_pose",
                                       "film_image", "text_features"]
    assert sidecar["modality"] == "language+pose" and sidecar["inputs"]["frame"]["shape"] == [1, 3, 64, 64]
    session = export_onnx.onnx_session(output, threads=1)
    assert [i.name for i in session.get_inputs()] == list(sidecar["inputs"])
    # 8 steps: the cache fills, then its oldest token leaves.
    assert run_episode(session, saved["policy"], "language+pose", steps=8) <= 1e-4


def test_the_general_graph_reproduces_every_modality(saved):
    output = saved["tmp"] / "any.onnx"
    assert export_onnx.export_step(saved["policy"], output, None) == step_input_names(None)
    session = export_onnx.onnx_session(output, threads=1)
    for modality in schema.MODALITIES:
        assert run_episode(session, saved["policy"], modality.name, steps=7) <= 1e-4, modality.name


def test_a_first_step_ignores_whatever_the_cache_holds(saved):
    """cache_valid=0 starts an episode: the graph fills the context with the current frame's token."""
    output = saved["tmp"] / "language_pose.onnx"
    if not output.is_file():
        export_onnx.export_step(saved["policy"], output, schema.MODALITY_BY_NAME["language+pose"].id)
    session = export_onnx.onnx_session(output, threads=1)
    names = [i.name for i in session.get_inputs()]
    _, observation = next(episode())
    shape = (1, CONTEXT_FRAMES - 1, saved["policy"].config.edge.token_dim)
    a = session.run(None, feed(saved["policy"], observation, np.zeros(shape, np.float32), False, names, 8))
    b = session.run(None, feed(saved["policy"], observation, np.full(shape, 7.0, np.float32), False, names, 8))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[2], b[2])
    c = session.run(None, feed(saved["policy"], observation, np.full(shape, 7.0, np.float32), True, names, 8))
    assert np.abs(c[0] - a[0]).max() > 1e-4  # a valid cache is used


@pytest.mark.parametrize("modality", ["image", "language+pose"])  # between them every branch used here
def test_onnxruntime_backend_of_select_action_equals_torch_streaming(saved, modality):
    # --policy.inference_backend=onnxruntime: the same select_action, steps run by the exported graph
    # (one per modality, exported on first use), the cache threaded through, reset per episode.
    torch_policy = copy.deepcopy(saved["policy"])
    ort_policy = copy.deepcopy(saved["policy"])
    for p in (torch_policy, ort_policy):
        p.config.inference_modality = modality
    ort_policy.config.inference_backend = "onnxruntime"
    worst = 0.0
    for _ in range(2):  # two episodes: reset() must restart the cache
        torch_policy.reset()
        ort_policy.reset()
        for _frame, observation in episode():
            expected = torch_policy.select_action(observation)
            worst = max(worst, float((ort_policy.select_action(observation) - expected).abs().max()))
    assert worst < 1e-4, worst
    # New weights reach the next step (the graph is re-exported), not a stale export.
    with torch.no_grad():
        for p in (torch_policy, ort_policy):
            p.model.action_head.bias.add_(0.5)
    _frame, observation = next(episode())
    torch_policy.reset()
    ort_policy.reset()
    expected = torch_policy.select_action(observation)
    assert float((ort_policy.select_action(observation) - expected).abs().max()) < 1e-4
    clone = copy.deepcopy(ort_policy)  # sessions are not copied: the copy exports again
    clone.reset()
    assert float((clone.select_action(observation) - expected).abs().max()) < 1e-4
