"""Streaming inference at batch 1 equals the uncached forward, runs each branch only when needed, and resets.

Small preset (the caching logic does not depend on the size). Over a 20-step episode per modality
id, with a goal image that is overwritten in place, a goal pose and a prompt that change mid-episode.
"""

from __future__ import annotations

import copy
from collections import Counter

import pytest
import torch

from lerobot_omnivla import schema
from tests.policy_helpers import make_policy, tiny_clip
from tests.test_released_edge import smooth_images

STEPS = 20
IMAGE_SIZE = 64
CONTEXT_PAD = 5  # the first frame fills the context (reference 4.4)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    torch.manual_seed(0)
    return make_policy(tiny_clip(tmp_path_factory.mktemp("clip"))).eval()


def episode(seed: int = 0):
    """Observations of one episode (batch 1). The goal image is one tensor, overwritten in place at step 8."""
    g = torch.Generator().manual_seed(seed)
    frames = [smooth_images(1, 3, IMAGE_SIZE, g).sigmoid() for _ in range(STEPS)]
    goal_image = smooth_images(1, 3, IMAGE_SIZE, g).sigmoid()
    second_goal = smooth_images(1, 3, IMAGE_SIZE, g).sigmoid()
    poses = [torch.tensor([[2.0, 0.5, 0.8, 0.6]]), torch.tensor([[1.0, -1.5, 0.6, -0.8]])]
    prompts = ["move toward the red box", "go to the blue chair"]
    for step, frame in enumerate(frames):
        if step == 8:
            goal_image.copy_(second_goal)  # same object, new pixels: the cache must notice
        yield frame, {
            schema.FRONT_IMAGE: frame,
            schema.GOAL_IMAGE: goal_image,
            schema.GOAL_POSE: poses[step >= 12],
            schema.GOAL_MASK: torch.tensor([[1.0, 1.0, 1.0, 0.0]]),
            schema.WAYPOINT_SPACING: torch.full((1, 1), 0.25),
            schema.TASK: [prompts[step >= 15]],
        }


class CallCounter:
    """Counts forward calls (and their batch sizes) of the named submodules while `active`."""

    def __init__(self, policy, names):
        self.active, self.calls, self.batches = False, Counter(), {}
        self.handles = [self._hook(policy, name) for name in names]

    def _hook(self, policy, name):
        module = policy.get_submodule(name)

        def hook(_module, args, _output):
            if self.active:
                self.calls[name] += 1
                if args:  # CLIP's text model is called with keyword arguments only
                    self.batches.setdefault(name, set()).add(args[0].shape[0])

        return module.register_forward_hook(hook)

    def remove(self):
        for handle in self.handles:
            handle.remove()


BRANCHES = ["model.obs_encoder", "model.goal_image_encoder", "model.satellite_encoder", "model.film",
            "model.goal_pose_encoder", "model.film.film_param_generator", "text_encoder.model"]


@pytest.mark.parametrize("modality", [m.name for m in schema.MODALITIES])
def test_streaming_equals_the_full_forward_at_every_step(policy, modality):
    policy = copy.deepcopy(policy)
    policy.config.inference_modality = modality
    uses = dict(zip(schema.GOAL_MODALITIES, schema.MODALITY_BY_NAME[modality].uses, strict=True))
    counter = CallCounter(policy, BRANCHES)
    policy.reset()
    seen: list[torch.Tensor] = []
    worst = 0.0
    for frame, observation in episode():
        counter.active = True
        streamed = policy.select_action(observation)
        counter.active = False
        seen.append(frame)
        context = torch.stack(([seen[0]] * CONTEXT_PAD + seen)[-6:], dim=1)
        full, _ = policy.predict_plan(observation, context)  # the uncached forward, all six frames
        worst = max(worst, (streamed - full).abs().max().item())
    counter.remove()
    assert worst <= 1e-5, worst
    calls = counter.calls
    # Each frame encoded once, at batch 1; the goal branches only when the modality uses them.
    assert calls["model.obs_encoder"] == STEPS and counter.batches["model.obs_encoder"] == {1}
    assert calls["model.goal_image_encoder"] == (STEPS if uses["image"] else 0)
    assert calls["model.satellite_encoder"] == (STEPS if uses["satellite"] else 0)
    assert calls["model.film"] == (STEPS if uses["language"] else 0)
    # Goal encodings that stay the same are reused: two poses, two prompts in this episode.
    assert calls["model.goal_pose_encoder"] == (2 if uses["pose"] else 0)
    assert calls["model.film.film_param_generator"] == (2 if uses["language"] else 0)
    assert calls["text_encoder.model"] == (2 if uses["language"] else 0)


def test_plans_depend_on_old_frames_and_on_the_goal(policy):
    """The equality above is meaningful: the plan moves with a 5-steps-old frame and with the goal image."""
    policy = copy.deepcopy(policy)
    policy.config.inference_modality = "image"
    observations = [obs for _, obs in episode(seed=3)][:6]
    policy.reset()
    for obs in observations:
        base = policy.select_action(obs)
    changed = dict(observations[0], **{schema.FRONT_IMAGE: 1.0 - observations[0][schema.FRONT_IMAGE]})
    policy.reset()
    for obs in [changed, *observations[1:]]:
        other = policy.select_action(obs)
    assert (other - base).abs().max() > 1e-4
    other_goal = dict(observations[-1], **{schema.GOAL_IMAGE: 1.0 - observations[-1][schema.GOAL_IMAGE]})
    assert (policy.select_action(other_goal) - base).abs().max() > 1e-4


def test_reset_drops_every_cache(policy):
    policy = copy.deepcopy(policy)
    policy.config.inference_modality = "language+pose"
    observations = [obs for _, obs in episode(seed=1)][:3]
    policy.reset()
    for obs in observations:
        policy.select_action(obs)
    assert policy._stream.cached == {"frame_tokens": 6, "goal_pose": 1, "goal_image": 0, "film": 1}
    assert len(policy.text_encoder._cache) == 1
    policy.reset()
    assert policy._stream.cached == {"frame_tokens": 0, "goal_pose": 0, "goal_image": 0, "film": 0}
    assert policy.text_encoder._cache == {}
    # After the reset the next frame starts a new episode: it fills the whole context.
    plan = policy.select_action(observations[2])
    context = torch.stack([observations[2][schema.FRONT_IMAGE]] * 6, dim=1)
    torch.testing.assert_close(plan, policy.predict_plan(observations[2], context)[0], rtol=0, atol=1e-5)


def test_flag_off_and_batches_over_one_use_the_full_forward(policy):
    policy = copy.deepcopy(policy)
    policy.config.inference_modality = "pose"
    counter = CallCounter(policy, ["model.obs_encoder"])
    _, observation = next(episode())
    policy.config.streaming_inference = False
    policy.reset()
    counter.active = True
    off = policy.select_action(observation)
    assert counter.batches["model.obs_encoder"] == {6}  # all six context frames, re-encoded
    policy.config.streaming_inference = True
    policy.reset()
    counter.batches.clear()
    on = policy.select_action(observation)
    assert counter.batches["model.obs_encoder"] == {1}
    torch.testing.assert_close(on, off, rtol=0, atol=1e-5)
    pair = {k: (v * 2 if k == schema.TASK else torch.cat([v, v])) for k, v in observation.items()}
    policy.reset()
    counter.batches.clear()
    both = policy.select_action(pair)
    counter.remove()
    assert counter.batches["model.obs_encoder"] == {12}
    torch.testing.assert_close(both, torch.cat([on, on]), rtol=0, atol=1e-5)


def test_packed_transformer_equals_the_module_and_follows_weight_updates(one_torch_thread):
    # The released width (1024, 4 heads, 4096 feed-forward), 2 layers to keep it quick.
    from lerobot_omnivla.policy.edge.packed_transformer import PackedTransformer

    torch.manual_seed(0)
    layer = torch.nn.TransformerEncoderLayer(1024, 4, 4096, activation="gelu", batch_first=True, norm_first=True)
    encoder = torch.nn.TransformerEncoder(layer, 2, enable_nested_tensor=False).eval()
    packed = PackedTransformer(encoder)
    tokens = torch.randn(1, 7, 1024)
    with torch.inference_mode():
        assert torch.allclose(packed.run(tokens), encoder(tokens), atol=1e-5, rtol=0)
        assert torch.allclose(packed.run(tokens[:, :6]), encoder(tokens[:, :6]), atol=1e-5, rtol=0)
    with torch.no_grad():  # what an optimizer step does: in place
        encoder.layers[1].linear2.weight.mul_(2.0)
    with torch.inference_mode():
        assert torch.allclose(packed.run(tokens), encoder(tokens), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="one sequence"):
        packed.run(torch.randn(2, 7, 1024))


def test_folded_copies_equal_the_towers_and_follow_weight_updates(one_torch_thread):
    from lerobot_omnivla.policy.edge.film import FiLMNetwork
    from lerobot_omnivla.policy.edge.folded import FoldedCopy
    from lerobot_omnivla.policy.edge.image_tower import ImageTower

    torch.manual_seed(0)
    tower = ImageTower("tf_efficientnet_b0", 6, 64, pretrained=False, dropout=0.1, drop_path_rate=0.0).eval()
    film = FiLMNetwork(16, 8, 2, (16, 16), 32).eval()
    for module in (*tower.modules(), *film.modules()):  # statistics a trained model would have
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.2, 0.2)
    fast_tower, fast_film = FoldedCopy(tower), FoldedCopy(film)
    images, film_image, text = torch.randn(1, 6, 96, 96), torch.randn(1, 3, 32, 32), torch.randn(1, 16)
    with torch.inference_mode():
        assert torch.allclose(fast_tower(images), tower(images), atol=1e-5, rtol=0)
        assert torch.allclose(fast_film(film_image, text), film(film_image, text), atol=1e-5, rtol=0)
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast_tower.get().modules())
    with torch.no_grad():  # an optimizer step and a BatchNorm statistics update, in place
        tower.encoder.conv_stem.weight.mul_(1.5)
        tower.encoder.bn1.running_var.mul_(2.0)
    with torch.inference_mode():
        assert torch.allclose(fast_tower(images), tower(images), atol=1e-5, rtol=0)


def test_streaming_works_in_a_forked_child_and_in_copies_after_the_parent_streamed(policy):
    # The goal towers' worker thread does not survive fork(): a child must start its own. Packed and
    # folded inference copies cannot be pickled: copies of a policy rebuild them.
    import multiprocessing
    import pickle

    global _FORKED
    _frame, observation = next(episode())
    observation = {**observation, schema.GOAL_MASK: torch.tensor([[0.0, 1.0, 0.0, 0.0]])}  # image goal: the worker runs
    policy.reset()
    expected = policy.select_action(observation)
    _FORKED = (policy, observation)
    with multiprocessing.get_context("fork").Pool(1) as pool:  # the child inherits the policy, no pickling
        got = pool.apply_async(_child_step).get(timeout=120)
    assert torch.allclose(got, expected, atol=1e-6)
    for clone in (copy.deepcopy(policy), pickle.loads(pickle.dumps(policy))):
        assert torch.allclose(_child_step(clone, observation), expected, atol=1e-6)


_FORKED = None


def _child_step(policy=None, observation=None):
    if policy is None:
        policy, observation = _FORKED
    policy.reset()
    return policy.select_action(observation)
