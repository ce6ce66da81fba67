"""`omnivla-train`: LeRobot's own `lerobot-train` loop on a weighted mixture of datasets.

    omnivla-train --mixture.config=recipes/omnivla_mixture.yaml --policy.type=omnivla \\
        --policy.device=cuda --batch_size=64 --steps=200000 --output_dir=outputs/omnivla_mix
    accelerate launch --num_processes 8 -m lerobot_omnivla.train_mixture --mixture=... (multi-GPU)

Every `lerobot-train` flag works (it *is* `lerobot.scripts.lerobot_train.train`); `--mixture=PATH` or
`--mixture.config=PATH` adds the mixture file (see `lerobot_omnivla.mixture.load_mixture`).

Why patching: LeRobot 0.6.1 rejects several datasets (`--dataset.repo_id` must be one id;
`make_dataset` raises NotImplementedError for a list) and always samples with the uniform
`EpisodeAwareSampler`. For the duration of the run, the two names `lerobot_train.py` imported
(`make_train_eval_datasets`, `EpisodeAwareSampler`) are replaced with a builder of a `MixtureDataset`
and a `WeightedMixtureSampler` factory; everything else (policy, processors with the mixture's stats,
optimizer, accelerate/DDP, checkpoints, resume) is LeRobot's code. `--dataset.repo_id/root` are set to
the first member (LeRobot's config needs one), so checkpoints are standard and load with
`--policy.path`, `lerobot-eval` and `lerobot-rollout`. The mixture file is copied into every
checkpoint (`checkpoints/<step>/pretrained_model/omnivla_mixture.yaml`, next to `train_config.json`)
and to `<output_dir>/omnivla_mixture.yaml`; resume with `--resume=true
--config_path=.../pretrained_model/train_config.json` (the checkpoint's mixture is used unless
`--mixture` is given): the sampler order is a function of (seed, epoch), so the run continues the
same data order.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import shutil
import sys
from pathlib import Path

from lerobot_omnivla.mixture import MixtureDataset, MixtureEntry, MixtureError, WeightedMixtureSampler, load_mixture

log = logging.getLogger(__name__)

MIXTURE_FLAGS = ("--mixture", "--mixture.config", "--mixture.path")
MIXTURE_FILE = "omnivla_mixture.yaml"  # the copy kept in each checkpoint's pretrained_model/ and output_dir


def split_mixture_argument(argv: list[str]) -> tuple[str | None, list[str]]:
    """(mixture file, the remaining lerobot-train arguments)."""
    path, rest, i = None, [], 0
    while i < len(argv):
        arg = argv[i]
        key = arg.split("=", 1)[0]
        if key in MIXTURE_FLAGS:
            if "=" in arg:
                path = arg.split("=", 1)[1]
            elif i + 1 < len(argv):
                path, i = argv[i + 1], i + 1
            else:
                raise SystemExit(f"omnivla-train: {arg} needs a file")
        else:
            rest.append(arg)
        i += 1
    return path, rest


def build_mixture(cfg, entries: list[MixtureEntry]) -> MixtureDataset:
    """Each member through LeRobot's own `make_dataset` (its delta_timestamps, transforms, backend)."""
    from lerobot.datasets.factory import make_dataset

    datasets = []
    for e in entries:
        member_cfg = copy_config(cfg)
        member_cfg.dataset = dataclasses.replace(cfg.dataset, repo_id=e.repo_id, root=e.root, episodes=None)
        datasets.append(make_dataset(member_cfg))
    mixture = MixtureDataset(datasets, entries)
    shares = ", ".join(f"{e.label}: w={e.weight:g}, {len(d)} frames, {d.meta.fps} fps"
                       for e, d in zip(entries, datasets, strict=True))
    logging.info(f"omnivla-train mixture of {len(datasets)} datasets ({shares})")
    return mixture


def copy_config(cfg):
    import copy

    return copy.copy(cfg)


@contextlib.contextmanager
def mixture_installed(entries: list[MixtureEntry], mixture_file: str | Path | None = None):
    """Patch `lerobot_train`'s dataset builder, sampler class and checkpoint writer while the block runs.

    With `mixture_file`, each checkpoint gets a copy of it next to its train_config.json (resume reads it).
    """
    from lerobot.scripts import lerobot_train
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR

    state: dict = {}

    def make_train_eval_datasets(cfg):
        if cfg.dataset.eval_split:
            raise MixtureError("--dataset.eval_split is not supported with a mixture (hold out episodes at "
                               "conversion time instead)")
        if cfg.dataset.streaming:
            raise MixtureError("--dataset.streaming is not supported with a mixture")
        state["dataset"] = build_mixture(cfg, entries)
        return state["dataset"], None

    def sampler_factory(dataset_from_indices, dataset_to_indices, episode_indices_to_use=None,
                        drop_n_first_frames=0, drop_n_last_frames=0, shuffle=True, seed=0,
                        absolute_to_relative_idx=None):
        return WeightedMixtureSampler.for_dataset(state["dataset"], seed=seed, drop_n_last_frames=drop_n_last_frames)

    original_save = lerobot_train.save_checkpoint

    def save_checkpoint(checkpoint_dir, *args, **kwargs):
        original_save(checkpoint_dir, *args, **kwargs)
        if mixture_file is not None:
            target = Path(checkpoint_dir) / PRETRAINED_MODEL_DIR / MIXTURE_FILE
            with contextlib.suppress(shutil.SameFileError):  # resuming from this very checkpoint
                shutil.copy(mixture_file, target)

    names = ("make_train_eval_datasets", "EpisodeAwareSampler", "save_checkpoint")
    saved = [getattr(lerobot_train, n) for n in names]
    for name, value in zip(names, (make_train_eval_datasets, sampler_factory, save_checkpoint), strict=True):
        setattr(lerobot_train, name, value)
    try:
        yield state
    finally:
        for name, value in zip(names, saved, strict=True):
            setattr(lerobot_train, name, value)


def _has_flag(args: list[str], name: str) -> bool:
    return any(a == name or a.startswith(name + "=") for a in args)


def _value(args: list[str], name: str) -> str | None:
    for i, a in enumerate(args):
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
        if a == name and i + 1 < len(args):
            return args[i + 1]
    return None


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    path, rest = split_mixture_argument(argv)
    resuming = _value(rest, "--resume") in ("true", "True", "1")
    config_path = _value(rest, "--config_path")
    if path is None and resuming and config_path:
        stored = Path(config_path).parent / MIXTURE_FILE
        if not stored.is_file():
            raise SystemExit(f"omnivla-train: resuming from {config_path}, but {stored} is missing; pass --mixture=FILE")
        path = str(stored)
    if path is None:
        raise SystemExit("omnivla-train: pass --mixture=FILE (or --mixture.config=FILE), e.g. "
                         "--mixture.config=recipes/omnivla_mixture.yaml; for one dataset use lerobot-train")
    entries = load_mixture(path)
    if not resuming and not _has_flag(rest, "--dataset.repo_id"):
        # LeRobot's config needs one dataset: the first member (recorded in train_config.json).
        rest.append(f"--dataset.repo_id={entries[0].repo_id}")
        if entries[0].root:
            rest.append(f"--dataset.root={entries[0].root}")
    output_dir = _value(rest, "--output_dir")

    from lerobot.scripts import lerobot_train
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    with mixture_installed(entries, path):
        saved_argv = sys.argv
        sys.argv = [saved_argv[0] if saved_argv else "omnivla-train", *rest]
        try:
            lerobot_train.train()  # parses sys.argv itself (@parser.wrap)
        finally:
            sys.argv = saved_argv
    if output_dir and Path(output_dir).is_dir():
        with contextlib.suppress(OSError, shutil.SameFileError):
            shutil.copy(path, Path(output_dir) / MIXTURE_FILE)


if __name__ == "__main__":
    main()
