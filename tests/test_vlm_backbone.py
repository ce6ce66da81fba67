"""`--policy.backbone=vlm`: the VLA on a tiny random SmolVLM, through the real `lerobot-train`.

Covers: the attention-mask layout (causal prefix, bidirectional action slots, masked goal tokens),
training 3 steps in `lerobot-train`, a checkpoint that rebuilds the policy in a fresh process without the
VLM's source folder, and masked modalities leaving the plan unchanged while used ones change it.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from lerobot_omnivla import schema
from lerobot_omnivla.policy.modeling_omnivla import OmniVLAPolicy
from lerobot_omnivla.policy.vlm import sequence
from tests.policy_helpers import random_observation
from tests.vlm_fixture import ENV, trained_vlm

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_attention_mask_layout():
    image_tokens = 2
    prompt_mask = torch.tensor([[1, 1, 0], [1, 1, 1]])
    ids = torch.tensor([schema.MODALITY_BY_NAME["pose"].id, schema.MODALITY_BY_NAME["image"].id])
    keys = sequence.key_mask(ids, image_tokens, prompt_mask)
    length = 2 * image_tokens + 1 + 3 + sequence.NUM_ACTION_SLOTS
    assert keys.shape == (2, length)
    goal, pose = slice(image_tokens, 2 * image_tokens), 2 * image_tokens
    assert not keys[0, goal].any() and keys[0, pose]  # pose modality: goal image masked, pose token kept
    assert keys[1, goal].all() and not keys[1, pose]  # image modality: the other way round
    assert not keys[0, pose + 3]  # prompt padding
    allowed = sequence.attention_mask_4d(keys, torch.float32)[:, 0] == 0
    prefix = length - sequence.NUM_ACTION_SLOTS
    # The prefix is causal and never sees a slot; every slot sees every other slot and the valid prefix.
    assert not allowed[1, 0, 1] and allowed[1, 1, 0]
    assert not allowed[:, :prefix, prefix:].any()
    assert allowed[:, prefix:, prefix:].all()
    assert torch.equal(allowed[:, prefix:, :prefix], keys[:, None, :prefix].expand(-1, sequence.NUM_ACTION_SLOTS, -1))
    # Positions skip the padding: the slots start at the same position whatever the batch's padding.
    positions = sequence.position_ids(prompt_mask, image_tokens)
    assert positions[0, prefix].item() == positions[1, prefix].item() - 1 == 2 * image_tokens + 1 + 2
    assert sequence.prompt_text("move toward red box", True) == "What action should the robot take to move toward red box?"
    assert sequence.prompt_text("move toward red box", False) == schema.NO_LANGUAGE


def test_lerobot_train_writes_a_self_contained_checkpoint():
    run = trained_vlm()
    model = run["checkpoint"]
    config = json.loads((model / "config.json").read_text())
    assert config["type"] == "omnivla" and config["backbone"] == "vlm"
    assert config["vlm"]["load_vlm_weights"] is False
    for name in ("model.safetensors", "train_config.json", "vlm/config.json", "vlm/tokenizer.json",
                 "vlm/tokenizer_config.json"):
        assert (model / name).is_file(), name
    log = run["log"].replace(" ", "")
    assert "action_mse" in run["log"] and "step:3" in log


def test_reload_gives_the_same_plan_in_a_fresh_process(tmp_path):
    model = trained_vlm()["checkpoint"]
    policy = OmniVLAPolicy.from_pretrained(model)
    observation = random_observation(seed=3)
    expected = policy.select_action(observation)
    assert expected.shape == (2, schema.ACTION_DIM) and torch.isfinite(expected).all()
    torch.save(observation, tmp_path / "observation.pt")
    script = (
        "import torch\n"
        "from lerobot_omnivla.policy.modeling_omnivla import OmniVLAPolicy\n"
        f"p = OmniVLAPolicy.from_pretrained({str(model)!r})\n"
        f"torch.save(p.select_action(torch.load({str(tmp_path / 'observation.pt')!r})), {str(tmp_path / 'plan.pt')!r})\n"
    )
    subprocess.run([sys.executable, "-c", script], env=ENV, check=True, timeout=300)
    torch.testing.assert_close(torch.load(tmp_path / "plan.pt"), expected, rtol=0, atol=1e-6)


# (modality, goal_mask, inputs it ignores, an input it uses)
CASES = [
    ("pose", [1, 0, 0, 0], (schema.GOAL_IMAGE, schema.TASK), schema.GOAL_POSE),
    ("image", [0, 1, 0, 0], (schema.GOAL_POSE, schema.TASK), schema.GOAL_IMAGE),
    ("language", [0, 0, 1, 0], (schema.GOAL_POSE, schema.GOAL_IMAGE), schema.TASK),
    ("pose+image", [1, 1, 0, 0], (schema.TASK,), schema.GOAL_IMAGE),
    ("language+pose", [1, 0, 1, 0], (schema.GOAL_IMAGE,), schema.GOAL_POSE),
]


def _perturb(observation: dict, key: str) -> dict:
    changed = dict(observation)
    if key == schema.TASK:
        changed[key] = ["turn around and find the blue door"] * len(observation[key])
    elif key == schema.GOAL_POSE:
        changed[key] = observation[key] + torch.tensor([2.0, -1.5, 0.0, 0.0])
    else:
        changed[key] = 1.0 - observation[key]
    return changed


@pytest.fixture(scope="module")
def trained_policy():
    return OmniVLAPolicy.from_pretrained(trained_vlm()["checkpoint"])


@pytest.mark.parametrize("name, goal_mask, ignored, used", CASES, ids=[c[0] for c in CASES])
def test_masked_modalities_do_not_change_the_plan(trained_policy, name, goal_mask, ignored, used):
    observation = random_observation(seed=7)
    observation[schema.GOAL_MASK] = torch.tensor([goal_mask] * 2, dtype=torch.float32)
    plan = trained_policy.predict_plan(observation, observation[schema.FRONT_IMAGE].unsqueeze(1))[0]
    for key in ignored:
        other = _perturb(observation, key)
        same = trained_policy.predict_plan(other, other[schema.FRONT_IMAGE].unsqueeze(1))[0]
        torch.testing.assert_close(same, plan, rtol=0, atol=0, msg=f"{name}: {key} changed the plan")
    other = _perturb(observation, used)
    changed = trained_policy.predict_plan(other, other[schema.FRONT_IMAGE].unsqueeze(1))[0]
    assert (changed - plan).abs().max() > 1e-5, f"{name}: {used} is used but did not change the plan"


def test_bad_backbone_settings_fail_with_clear_errors(tmp_path):
    from lerobot_omnivla.policy.configuration_omnivla import OmniVLAConfig
    from lerobot_omnivla.policy.vlm.loading import load_vlm

    with pytest.raises(ValueError, match=r"policy.backbone='clip'.*\['edge', 'vlm'\]"):
        OmniVLAConfig(backbone="clip")
    with pytest.raises(ValueError, match="policy.dtype='float16'"):
        OmniVLAConfig(backbone="vlm", dtype="float16")
    with pytest.raises(OSError, match=r"could not load the VLM from .*missing.*--policy.vlm.model_name"):
        load_vlm(str(tmp_path / "missing"), pretrained=False, num_layers=2)
