"""A weighted mixture of LeRobotDatasets for `lerobot-train`'s own loop (used by `omnivla-train`).

LeRobot 0.6.1 trains on one dataset (a list `--dataset.repo_id` raises NotImplementedError, and its
sampler is the uniform `EpisodeAwareSampler`). The paper samples LeLaN : GNM : FrodoBots : BDD-V =
4:1:1:1 regardless of their sizes. This module gives `train()` what it reads from a dataset:

* `MixtureDataset`: the concatenation of the member datasets (global index = offset + local index),
  with `meta` (`MixtureMeta`: `features`, `stats`, `episodes` boundaries, `camera_keys`, `fps`,
  `has_language_columns`, ...), `num_frames`, `num_episodes`, `episodes`, `absolute_to_relative_idx`.
  Normalisation stats are LeRobot's `aggregate_stats` over the members with each member's `count`
  set to its share of the *sampled* frames (weight / sum of weights x total), so mean and std describe
  the data the policy sees; min and max are the plain union.
* `WeightedMixtureSampler`: `EpisodeAwareSampler`'s interface (`__iter__`, `__len__`, `set_epoch`,
  `state_dict`/`load_state_dict`, works with `compute_sampler_state`): each epoch of `len()` draws
  picks a member with probability weight / sum(weights), then a frame uniformly among that member's
  usable frames; the draw is a pure function of (seed, epoch), so every DDP rank builds the same order
  and a resumed run continues it exactly.

Members must have the same feature keys, dtypes and shapes (so images of different sizes fail, naming
the datasets and the key); different fps work, because each member resolves its own `delta_timestamps`
and in this project every dataset runs at its source's policy step rate (one frame = one policy step);
`meta.fps` reports the first member's rate.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["MixtureEntry", "load_mixture", "MixtureMeta", "MixtureDataset", "WeightedMixtureSampler",
           "MixtureError"]


class MixtureError(ValueError):
    """A mixture that cannot be trained on (names the datasets and the field)."""


@dataclass(frozen=True)
class MixtureEntry:
    """One member: a LeRobotDataset (`repo_id`, local `root` or None for the Hub cache) and its weight."""

    repo_id: str
    root: str | None = None
    weight: float = 1.0
    name: str | None = None  # label in logs; default the repo id

    @property
    def label(self) -> str:
        return self.name or self.repo_id


def load_mixture(path: str | Path) -> list[MixtureEntry]:
    """Read a mixture file (YAML or JSON): `{"datasets": [{repo_id, root, weight[, name]}, ...]}`.
    Relative roots are relative to the file's folder."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mixture file {path} not found")
    data = yaml.safe_load(path.read_text()) if path.suffix in (".yaml", ".yml") else json.loads(path.read_text())
    items = data.get("datasets") if isinstance(data, dict) else None
    if not items:
        raise MixtureError(f"{path}: expected a 'datasets:' list of {{repo_id, root, weight}}")
    entries = []
    for i, item in enumerate(items):
        if not isinstance(item, dict) or "repo_id" not in item:
            raise MixtureError(f"{path}: datasets[{i}] needs a repo_id (got {item!r})")
        unknown = set(item) - {"repo_id", "root", "weight", "name"}
        if unknown:
            raise MixtureError(f"{path}: datasets[{i}] has unknown keys {sorted(unknown)}")
        weight = float(item.get("weight", 1.0))
        if not weight > 0:
            raise MixtureError(f"{path}: datasets[{i}] ({item['repo_id']}) weight must be > 0, got {weight}")
        root = item.get("root")
        if root is not None and not Path(root).is_absolute():
            root = str((path.parent / root).resolve())
        entries.append(MixtureEntry(str(item["repo_id"]), root, weight, item.get("name")))
    return entries


def _check_compatible(metas: list, labels: list[str]) -> None:
    ref = metas[0].features
    for meta, label in zip(metas[1:], labels[1:], strict=True):
        feats = meta.features
        if set(feats) != set(ref):
            raise MixtureError(f"mixture datasets {labels[0]} and {label} have different columns: only in "
                               f"{labels[0]}: {sorted(set(ref) - set(feats))}, only in {label}: "
                               f"{sorted(set(feats) - set(ref))}")
        for key, spec in ref.items():
            other = feats[key]
            if spec["dtype"] != other["dtype"] or tuple(spec["shape"]) != tuple(other["shape"]):
                raise MixtureError(
                    f"mixture datasets {labels[0]} and {label} differ in {key!r}: {spec['dtype']} "
                    f"{tuple(spec['shape'])} vs {other['dtype']} {tuple(other['shape'])}; convert them with the "
                    "same --image-size (batches stack frames of every dataset)")


def mixture_stats(metas: list, weights: np.ndarray) -> dict:
    """LeRobot's `aggregate_stats` over the members, each counted by its share of the sampled frames."""
    from lerobot.datasets.compute_stats import aggregate_stats

    total = sum(m.total_frames for m in metas)
    shares = weights / weights.sum()
    stats_list = []
    for meta, share in zip(metas, shares, strict=True):
        # make_dataset puts ImageNet camera stats in as torch tensors; aggregate_stats wants numpy.
        stats = {key: {s: np.asarray(v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else v)
                       for s, v in feature.items()} for key, feature in meta.stats.items()}
        for feature in stats.values():
            feature["count"] = np.full(np.shape(feature.get("count", [0])) or (1,), share * total, dtype=np.float64)
        stats_list.append(stats)
    return aggregate_stats(stats_list)


class MixtureMeta:
    """What `train()` reads from `dataset.meta`; anything else is the first member's."""

    def __init__(self, datasets: list, entries: list[MixtureEntry]):
        metas = [d.meta for d in datasets]
        labels = [e.label for e in entries]
        _check_compatible(metas, labels)
        self._first = metas[0]
        self.members = labels
        self.weights = np.array([e.weight for e in entries], dtype=np.float64)
        self.features = metas[0].features
        self.fps = metas[0].fps
        self.fps_per_dataset = {label: m.fps for label, m in zip(labels, metas, strict=True)}
        self.camera_keys = list(metas[0].camera_keys)
        self.video_keys = list(metas[0].video_keys)
        self.image_keys = list(metas[0].image_keys)
        self.has_language_columns = any(getattr(m, "has_language_columns", False) for m in metas)
        self.stats = mixture_stats(metas, self.weights)
        starts, ends, offset = [], [], 0
        for d in datasets:
            ep = d.meta.episodes
            starts += [int(x) + offset for x in ep["dataset_from_index"]]
            ends += [int(x) + offset for x in ep["dataset_to_index"]]
            offset += d.meta.total_frames
        self.episodes = {"dataset_from_index": starts, "dataset_to_index": ends}
        self.total_frames = offset
        self.total_episodes = len(starts)
        self.repo_id = "+".join(e.repo_id for e in entries)

    def __getattr__(self, name: str) -> Any:  # robot_type, info, tasks, ...: the first member's
        return getattr(self._first, name)


class MixtureDataset(torch.utils.data.Dataset):
    """The members one after another; frames keep their own `index`/`episode_index` (per member)."""

    def __init__(self, datasets: list, entries: list[MixtureEntry]):
        if len(datasets) != len(entries) or not datasets:
            raise MixtureError("a mixture needs one dataset per entry, at least one")
        for d, e in zip(datasets, entries, strict=True):
            if getattr(d, "episodes", None) is not None or getattr(d, "absolute_to_relative_idx", None):
                raise MixtureError(f"{e.label}: episode subsets are not supported in a mixture (use all episodes)")
        self.datasets, self.entries = list(datasets), list(entries)
        self.meta = MixtureMeta(self.datasets, self.entries)
        self.sizes = np.array([len(d) for d in self.datasets], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)[:-1]])
        self.episodes = None  # every episode of every member (what EpisodeAwareSampler reads)
        self.absolute_to_relative_idx = None
        self.fps = self.meta.fps
        self.features = self.meta.features

    @property
    def num_frames(self) -> int:
        return int(self.sizes.sum())

    @property
    def num_episodes(self) -> int:
        return self.meta.total_episodes

    def member_of(self, index: int) -> int:
        """Which member a global frame index belongs to."""
        return int(np.searchsorted(self.offsets, index, side="right") - 1)

    def __len__(self) -> int:
        return self.num_frames

    def __getitem__(self, index: int) -> dict:
        k = self.member_of(int(index))
        return self.datasets[k][int(index) - int(self.offsets[k])]


class WeightedMixtureSampler:
    """Draw frames by member weight, uniformly inside a member (see the module docstring).

    `ranges`: per member, (episode start indices, episode end indices) in global frame indices.
    `num_samples`: draws per epoch (default: the usable frames of all members, like one pass).
    """

    def __init__(self, ranges: list[tuple[Any, Any]], weights, seed: int = 0, drop_n_last_frames: int = 0,
                 num_samples: int | None = None):
        weights = np.asarray(weights, dtype=np.float64)
        if len(weights) != len(ranges) or not (weights > 0).all():
            raise MixtureError(f"need one positive weight per dataset, got {weights.tolist()} for {len(ranges)}")
        self._starts, self._cum = [], []
        for from_idx, to_idx in ranges:
            starts = np.asarray(from_idx, dtype=np.int64)
            lengths = np.asarray(to_idx, dtype=np.int64) - drop_n_last_frames - starts
            keep = lengths > 0
            if not keep.any():
                raise MixtureError("a mixture dataset has no usable frame after drop_n_last_frames")
            self._starts.append(starts[keep])
            self._cum.append(np.cumsum(lengths[keep]))
        self.usable = np.array([c[-1] for c in self._cum], dtype=np.int64)
        self.probabilities = weights / weights.sum()
        self.seed = int(seed)
        self._num = int(num_samples) if num_samples is not None else int(self.usable.sum())
        self._epoch, self._start_index = 0, 0

    @classmethod
    def for_dataset(cls, dataset: MixtureDataset, seed: int = 0, drop_n_last_frames: int = 0,
                    num_samples: int | None = None) -> WeightedMixtureSampler:
        ranges = []
        for d, off in zip(dataset.datasets, dataset.offsets, strict=True):
            ep = d.meta.episodes
            ranges.append((np.asarray(ep["dataset_from_index"]) + off, np.asarray(ep["dataset_to_index"]) + off))
        return cls(ranges, dataset.meta.weights, seed, drop_n_last_frames, num_samples)

    def set_epoch(self, epoch: int) -> None:
        self._epoch = epoch

    def state_dict(self) -> dict:
        return {"epoch": self._epoch, "start_index": self._start_index}

    def load_state_dict(self, state: dict) -> None:
        self._epoch, self._start_index = int(state["epoch"]), int(state["start_index"])

    # Draws are generated in blocks, each from its own (seed, epoch, block) stream, so an epoch over the
    # ~140 M frames of the paper's mixture never sits in memory at once (8 bytes x 3 arrays per draw).
    BLOCK = 1 << 20

    def block_order(self, epoch: int, block: int) -> tuple[np.ndarray, np.ndarray]:
        """(member per draw, global frame index per draw) of draws [block * BLOCK, (block + 1) * BLOCK)."""
        count = min(self.BLOCK, self._num - block * self.BLOCK)
        rng = np.random.default_rng([self.seed, epoch, block])
        members = rng.choice(len(self.probabilities), size=count, p=self.probabilities)
        positions = np.floor(rng.random(count) * self.usable[members]).astype(np.int64)
        frames = np.empty(count, dtype=np.int64)
        for k in range(len(self.usable)):
            sel = members == k
            pos = positions[sel]
            episode = np.searchsorted(self._cum[k], pos, side="right")
            before = np.where(episode > 0, self._cum[k][np.maximum(episode - 1, 0)], 0)
            frames[sel] = self._starts[k][episode] + pos - before
        return members, frames

    def epoch_order(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
        """(member per draw, global frame index per draw) of a whole epoch: a pure function of (seed, epoch)."""
        blocks = [self.block_order(epoch, b) for b in range(-(-self._num // self.BLOCK))]
        return np.concatenate([m for m, _ in blocks]), np.concatenate([f for _, f in blocks])

    def __iter__(self):
        epoch, start = self._epoch, self._start_index
        self._epoch, self._start_index = self._epoch + 1, 0  # advance eagerly, as EpisodeAwareSampler does
        return self._draws(epoch, start)

    def _draws(self, epoch: int, start: int):
        for block in range(start // self.BLOCK, -(-self._num // self.BLOCK)):
            _, frames = self.block_order(epoch, block)
            yield from frames[max(0, start - block * self.BLOCK):].tolist()

    def __len__(self) -> int:
        return self._num
