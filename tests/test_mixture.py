"""The weighted mixture: sampler shares and resume, the mixture dataset's meta and stats, clear errors,
and a real `omnivla-train` run (LeRobot's train loop) on two converted fixtures."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dataset_converters import gnm
from lerobot.datasets.sampler import compute_sampler_state
from lerobot_omnivla.mixture import (MixtureDataset, MixtureEntry, MixtureError, WeightedMixtureSampler,
                                     load_mixture, mixture_stats)
from lerobot_omnivla.train_mixture import split_mixture_argument
from tests.gnm_fixture import write_gnm_fixture

ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
RECIPE = Path(__file__).parents[1] / "recipes" / "omnivla_mixture.yaml"


def _ranges(episode_lengths_per_member):
    """Global (starts, ends) per member for members laid out one after another."""
    out, offset = [], 0
    for lengths in episode_lengths_per_member:
        ends = offset + np.cumsum(lengths)
        out.append((ends - np.asarray(lengths), ends))
        offset = int(ends[-1])
    return out


def test_recipe_is_the_papers_4_1_1_1_mixture():
    entries = load_mixture(RECIPE)
    assert [(e.name, e.weight) for e in entries] == [("lelan", 4), ("gnm", 1), ("frodobots", 1), ("bdd", 1)]
    assert all(Path(e.root).is_absolute() for e in entries)  # relative to the file


def test_shares_over_200_batches_follow_the_weights_not_the_sizes():
    # Sizes 30 : 2000 : 400 : 90 frames, weights 4 : 1 : 1 : 1.
    ranges = _ranges([[10, 20], [500, 700, 800], [400], [30, 30, 30]])
    sampler = WeightedMixtureSampler(ranges, [4, 1, 1, 1], seed=3, drop_n_last_frames=1)
    batch, batches = 8, 200
    it = iter(sampler)
    drawn = np.array([next(it) for _ in range(batch * batches)])
    member = np.searchsorted([r[0][0] for r in ranges], drawn, side="right") - 1
    shares = np.bincount(member, minlength=4) / len(drawn)
    np.testing.assert_allclose(shares, [4 / 7, 1 / 7, 1 / 7, 1 / 7], atol=0.05)
    # Every draw is a usable frame: inside an episode, never its dropped last frame.
    for k, (starts, ends) in enumerate(ranges):
        d = drawn[member == k]
        ep = np.searchsorted(ends, d, side="right")
        assert (d >= starts[ep]).all() and (d < ends[ep] - 1).all()
    assert len(sampler) == sum(int(e[-1] - s[0]) - len(s) for s, e in ranges)


def test_resume_continues_the_same_order():
    ranges = _ranges([[7, 9], [25], [4, 4, 4]])  # 53 usable frames: 14 batches of 4 per epoch
    batch, processes, step = 4, 1, 16  # the checkpoint's step: 2 batches into epoch 1
    full = WeightedMixtureSampler(ranges, [2, 1, 1], seed=11)
    uninterrupted = [list(iter(full)) for _ in range(3)]  # epochs 0, 1, 2 of an uninterrupted run
    resumed = WeightedMixtureSampler(ranges, [2, 1, 1], seed=11)
    state = compute_sampler_state(step, len(resumed), batch, processes)  # what lerobot_train.py computes
    assert state == {"epoch": 1, "start_index": 8}
    resumed.load_state_dict(state)
    assert list(iter(resumed)) == uninterrupted[1][8:]
    assert list(iter(resumed)) == uninterrupted[2]
    # Another seed gives another order; the same (seed, epoch) always the same one.
    assert list(iter(WeightedMixtureSampler(ranges, [2, 1, 1], seed=12))) != uninterrupted[0]
    assert list(iter(WeightedMixtureSampler(ranges, [2, 1, 1], seed=11))) == uninterrupted[0]


def test_epochs_are_drawn_in_blocks_and_resume_inside_a_block():
    # Blocks of 5 draws (the real size is 2**20): iteration, the whole-epoch order and a resume that
    # starts mid-block agree, and no block holds more than its share.
    ranges = _ranges([[7, 9], [25], [4, 4, 4]])
    sampler = WeightedMixtureSampler(ranges, [2, 1, 1], seed=5, num_samples=23)
    sampler.BLOCK = 5
    members, frames = sampler.epoch_order(0)
    assert len(frames) == 23 and len(sampler.block_order(0, 4)[1]) == 3
    assert list(iter(sampler)) == frames.tolist()
    sampler.load_state_dict({"epoch": 0, "start_index": 12})
    assert list(iter(sampler)) == frames[12:].tolist()


def test_mixture_argument_forms():
    for args in (["--mixture=m.yaml", "--steps=3"], ["--mixture.config=m.yaml", "--steps=3"],
                 ["--mixture", "m.yaml", "--steps=3"]):
        assert split_mixture_argument(args) == ("m.yaml", ["--steps=3"])


@pytest.fixture(scope="module")
def members(tmp_path_factory):
    """Two converted GNM fixtures (recon 4 Hz, tartan_drive at its own spacing) and one at 32x32."""
    tmp = tmp_path_factory.mktemp("mix")
    fx = write_gnm_fixture(tmp / "raw", T=8, image_size=(80, 60))
    a, b, small = tmp / "recon", tmp / "tartan", tmp / "recon32"
    gnm.convert(fx.recon, "recon", "local/recon", a, image_size=(64, 64), progress=False)
    gnm.convert(fx.tartan, "tartan_drive", "local/tartan", b, image_size=(64, 64), progress=False)
    gnm.convert(fx.tartan, "tartan_drive", "local/tartan32", small, image_size=(32, 32), progress=False)
    return {"tmp": tmp, "a": a, "b": b, "small": small}


def _load(repo_id, root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root, video_backend="pyav")


def test_mixture_dataset_meta_stats_and_items(members):
    da, db = _load("local/recon", members["a"]), _load("local/tartan", members["b"])
    entries = [MixtureEntry("local/recon", str(members["a"]), 3.0), MixtureEntry("local/tartan", str(members["b"]), 1.0)]
    mix = MixtureDataset([da, db], entries)
    assert mix.num_frames == len(da) + len(db) and mix.num_episodes == da.num_episodes + db.num_episodes
    assert mix.meta.episodes["dataset_from_index"][da.num_episodes] == len(da)  # b's episodes follow a's
    assert mix.meta.camera_keys == da.meta.camera_keys and mix.meta.features == da.meta.features
    item = mix[len(da) + 2]
    ref = db[2]
    assert int(item["frame_index"]) == int(ref["frame_index"]) and (item["action"] == ref["action"]).all()
    # Stats: min/max the union; mean weighted by the sampled share (3:1), not by frame counts.
    spacing = "observation.waypoint_spacing"
    sa, sb = da.meta.stats[spacing], db.meta.stats[spacing]
    np.testing.assert_allclose(mix.meta.stats[spacing]["mean"], 0.75 * sa["mean"] + 0.25 * sb["mean"], rtol=1e-6)
    np.testing.assert_allclose(mix.meta.stats[spacing]["max"], np.maximum(sa["max"], sb["max"]))
    assert mix.meta.stats.keys() == mixture_stats([da.meta], np.ones(1)).keys()


def test_different_image_sizes_fail_naming_the_datasets(members):
    da, ds = _load("local/recon", members["a"]), _load("local/tartan32", members["small"])
    entries = [MixtureEntry("local/recon", str(members["a"])), MixtureEntry("local/tartan32", str(members["small"]))]
    with pytest.raises(MixtureError, match=r"local/recon and local/tartan32 differ in 'observation\.images\.front'.*"
                                           r"\(64, 64, 3\) vs video \(32, 32, 3\)"):
        MixtureDataset([da, ds], entries)


def test_omnivla_train_runs_lerobots_loop_and_writes_a_loadable_checkpoint(members):
    from lerobot_omnivla.policy.modeling_omnivla import OmniVLAPolicy
    from tests.policy_helpers import random_observation, tiny_clip

    tmp = members["tmp"]
    mixture = tmp / "mixture.yaml"
    mixture.write_text(f"datasets:\n  - {{repo_id: local/recon, root: {members['a']}, weight: 4}}\n"
                       f"  - {{repo_id: local/tartan, root: {members['b']}, weight: 1}}\n")
    clip = tiny_clip(tmp / "clip")
    out = tmp / "run"
    cmd = [sys.executable, "-m", "lerobot_omnivla.train_mixture", f"--mixture.config={mixture}",
           "--policy.type=omnivla", "--policy.edge.preset=small", "--policy.pretrained_backbones=false",
           f"--policy.edge.text_encoder={clip}", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--dataset.video_backend=pyav", "--wandb.enable=false", "--steps=3", "--save_freq=3", "--log_freq=1",
           "--batch_size=4", "--num_workers=0", f"--output_dir={out}"]
    run = subprocess.run(cmd, cwd=tmp, env=ENV, capture_output=True, text=True, timeout=600)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-6000:]
    assert "mixture of 2 datasets" in log and "step:3" in log.replace(" ", "")
    model = out / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((model / "train_config.json").read_text())["dataset"]["repo_id"] == "local/recon"
    assert (out / "omnivla_mixture.yaml").is_file()
    policy = OmniVLAPolicy.from_pretrained(model)
    plan = policy.select_action(random_observation(seed=1))
    assert plan.shape[-1] == 32 and bool(plan.isfinite().all())
    # Resume from the checkpoint alone: its copy of the mixture is used (no --mixture flag).
    assert (model / "omnivla_mixture.yaml").read_text() == mixture.read_text()
    resume = [sys.executable, "-m", "lerobot_omnivla.train_mixture", "--resume=true",
              f"--config_path={model / 'train_config.json'}", "--steps=5", "--save_freq=5"]
    run = subprocess.run(resume, cwd=tmp, env=ENV, capture_output=True, text=True, timeout=600)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-6000:]
    assert "mixture of 2 datasets" in log and "step:5" in log.replace(" ", "")
    assert (out / "checkpoints" / "000005" / "pretrained_model" / "omnivla_mixture.yaml").is_file()
