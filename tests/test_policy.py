"""The omnivla policy in isolation: structure, modality masking, losses, context, save and reload."""

from __future__ import annotations

import copy

import pytest
import torch

from lerobot_omnivla import schema
from lerobot_omnivla.policy.modality import allowed_modalities, inference_modality_ids, sample_modality_ids
from lerobot_omnivla.policy.modeling_omnivla import OmniVLAPolicy
from tests.policy_helpers import make_policy, random_observation, tiny_clip, training_batch

# Reference 1.7: parameters of the released OmniVLA-edge.
RELEASED_TOTAL = 108_305_527
UNUSED_IN_FORWARD = {  # kept in the released state dict, never used in its forward
    "decoder.sa_layer (template layer deep-copied by nn.TransformerEncoder)": 12_596_224,
    "3 x EfficientNet _fc classifier (1280 -> 1000)": 3 * 1_281_000,
    "film_model.final_classifier": 1_651_210,
}


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory):
    return tiny_clip(tmp_path_factory.mktemp("clip"))


@pytest.fixture(scope="module")
def policy(clip_dir):
    torch.manual_seed(0)
    return make_policy(clip_dir).eval()


def test_released_configuration_matches_the_released_parameter_count(tmp_path, capsys):
    # A 512-d text feature as CLIP ViT-B/32's, so the FiLM generator has the released shape.
    clip = tiny_clip(tmp_path / "clip512", projection_dim=512)
    released = make_policy(clip, preset="released")
    ours = sum(p.numel() for p in released.model.parameters())
    expected = RELEASED_TOTAL - sum(UNUSED_IN_FORWARD.values())
    with capsys.disabled():
        print(f"\nOmniVLA-edge (released configuration): {ours:,} parameters; released checkpoint "
              f"{RELEASED_TOTAL:,} = {ours:,} + unused {UNUSED_IN_FORWARD}")
    assert ours == expected == 90_215_093


def test_modality_dropout_draws_only_available_modalities():
    gnm = torch.tensor([[1.0, 1.0, 0.0, 0.0]] * 3000)
    ids = sample_modality_ids(gnm, torch.zeros(3000), {m.name: 1.0 for m in schema.MODALITIES}, {},
                              generator=torch.Generator().manual_seed(0))
    counts = torch.bincount(ids, minlength=9).float() / 3000
    assert set(ids.unique().tolist()) == {4, 5, 6}  # pose, pose+image, image: GNM's reference draw
    assert torch.allclose(counts[[4, 5, 6]], torch.full((3,), 1 / 3), atol=0.03)
    lelan = torch.tensor([[1.0, 1.0, 1.0, 0.0]] * 3000)
    weights = {"image": 0.2, "language": 0.6, "language+pose": 0.2}
    ids = sample_modality_ids(lelan, torch.ones(3000), {}, weights, generator=torch.Generator().manual_seed(1))
    counts = torch.bincount(ids, minlength=9).float() / 3000
    assert torch.allclose(counts[[6, 7, 8]], torch.tensor([0.2, 0.6, 0.2]), atol=0.03)
    with pytest.raises(ValueError, match="no goal modality"):
        sample_modality_ids(torch.zeros(1, 4), torch.zeros(1), {"pose": 1.0}, {})


def test_inference_modality_follows_what_is_given():
    masks = torch.tensor([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 1, 0, 0], [1, 0, 1, 0], [1, 1, 0, 1]]).float()
    assert inference_modality_ids(masks, None).tolist() == [4, 6, 7, 5, 8, 3]
    assert inference_modality_ids(masks, "image").tolist() == [6] * 6
    assert allowed_modalities(masks)[3].nonzero().flatten().tolist() == [4, 5, 6]
    with pytest.raises(ValueError, match="no goal given"):
        inference_modality_ids(torch.zeros(1, 4), None)


@pytest.mark.parametrize("modality", [m.name for m in schema.MODALITIES])
def test_masked_inputs_have_no_effect(clip_dir, policy, modality):
    policy = copy.deepcopy(policy)
    policy.config.inference_modality = modality
    uses = dict(zip(schema.GOAL_MODALITIES, schema.MODALITY_BY_NAME[modality].uses, strict=True))
    base = random_observation(seed=1)
    changed = dict(base)
    if not uses["pose"]:
        changed[schema.GOAL_POSE] = base[schema.GOAL_POSE] * -7.0
    if not uses["image"]:
        changed[schema.GOAL_IMAGE] = torch.rand_like(base[schema.GOAL_IMAGE])
    if not uses["language"]:
        changed[schema.TASK] = ["move toward the blue chair"] * 2
    policy.reset()
    before = policy.select_action(base)
    policy.reset()
    after = policy.select_action(changed)
    torch.testing.assert_close(after, before, rtol=0, atol=1e-6)
    # ...while a used input does change the plan (the check above could fail).
    used = dict(base)
    if uses["pose"]:
        used[schema.GOAL_POSE] = base[schema.GOAL_POSE] * -7.0
    elif uses["image"]:
        used[schema.GOAL_IMAGE] = torch.rand_like(base[schema.GOAL_IMAGE])
    elif uses["language"]:
        used[schema.TASK] = ["move toward the blue chair"] * 2
    policy.reset()
    if uses["pose"] or uses["image"] or uses["language"]:  # satellite-only has nothing else to vary
        assert (policy.select_action(used) - before).abs().max() > 1e-6


def test_forward_reports_each_loss_term_and_has_no_nan_without_object_goals(policy):
    policy = copy.deepcopy(policy).train()
    loss, logs = policy.forward(training_batch(object_goal=0.0))
    assert torch.isfinite(loss)
    assert logs["object_loss"] == 0.0
    for key in ("action_mse", "smooth_loss", "distance_loss"):
        assert key in logs
    # Every modality has its keys, whatever the batch holds (DDP all-reduces a fixed meter set);
    # the parts add up to the batch's action MSE.
    drawable = [name for name, w in policy.config.modality_weights.items() if w > 0]
    assert {f"share_{n}" for n in drawable} | {f"mse_part_{n}" for n in drawable} <= logs.keys()
    assert sum(logs[f"mse_part_{n}"] for n in drawable) == pytest.approx(logs["action_mse"], rel=1e-5)
    assert sum(logs[f"share_{n}"] for n in drawable) == pytest.approx(1.0)
    loss.backward()
    trained = [n for n, p in policy.named_parameters() if p.requires_grad]
    assert not any(n.startswith("text_encoder") for n in trained)  # CLIP stays frozen
    per_sample, _ = policy.forward(training_batch(object_goal=1.0), reduction="none")
    assert per_sample.shape == (4,) and torch.isfinite(per_sample).all()


def test_plan_format(policy):
    policy.reset()
    plan = policy.select_action(random_observation()).view(2, 8, 4)
    torch.testing.assert_close(plan[..., 2:].norm(dim=-1), torch.ones(2, 8))


def test_select_action_keeps_the_context_at_the_policy_rate(policy):
    frames = [random_observation(seed=s) for s in range(8)]
    policy.reset()
    for step in frames:
        plan = policy.select_action(step)
    # The last call saw frames 2..7 as its context, oldest first.
    context = torch.stack([f[schema.FRONT_IMAGE] for f in frames[2:]], dim=1)
    direct, _ = policy.predict_plan(frames[-1], context)
    torch.testing.assert_close(plan, direct)
    policy.reset()
    first = policy.select_action(frames[0])
    repeated = torch.stack([frames[0][schema.FRONT_IMAGE]] * 6, dim=1)
    torch.testing.assert_close(first, policy.predict_plan(frames[0], repeated)[0])


def test_text_features_are_computed_once_per_prompt(policy):
    policy = copy.deepcopy(policy)
    policy.config.inference_modality = "language"
    policy.text_encoder.clear_cache()
    policy.reset()
    policy.select_action(random_observation(prompt="move toward red box"))
    policy.select_action(random_observation(prompt="move toward red box"))
    assert list(policy.text_encoder._cache) == ["move toward red box"]


def test_save_and_reload_gives_the_same_plan(policy, tmp_path):
    observation = random_observation(seed=3)
    policy.reset()
    before = policy.select_action(observation)
    policy.save_pretrained(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "text_encoder" / "tokenizer.json").is_file()
    reloaded = OmniVLAPolicy.from_pretrained(tmp_path / "ckpt")
    after = reloaded.select_action(observation)
    torch.testing.assert_close(after, before, rtol=0, atol=1e-6)
