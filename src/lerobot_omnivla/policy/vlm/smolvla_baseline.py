"""A SmolVLA-ready copy of a converted dataset: `observation.state` = `observation.goal_pose`.

LeRobot's `--policy.type=smolvla` reads its state from `observation.state`, every camera
(`observation.images.front` and `observation.images.goal` here) and the language from `task`. LeRobot
0.6.1 applies `--rename_map` only when a pretrained policy is given (`lerobot-train --policy.path=...`,
`lerobot-eval`), so training SmolVLA from the VLM (no SmolVLA checkpoint) needs the column in the
dataset. This copies the dataset with LeRobot's own `add_features` (videos copied, not re-encoded) and
gives the new column the statistics of the goal pose (the same numbers).

    python -m lerobot_omnivla.policy.vlm.smolvla_baseline --root data/gnm --repo-id user/gnm \\
        --output data/gnm_smolvla
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_omnivla import schema

STATE = "observation.state"


def add_state_column(root: str | Path, repo_id: str, output: str | Path, output_repo_id: str | None = None) -> Path:
    """Copy the converted dataset at `root` to `output` with `observation.state` (4,) = the goal pose
    (x, y in metres, cos, sin of the relative heading; robot frame). Returns `output`."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.dataset_tools import add_features

    dataset = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    if schema.GOAL_POSE not in dataset.meta.features:
        raise ValueError(f"{root}: no {schema.GOAL_POSE!r} column (expected a dataset from omnivla-convert)")
    if STATE in dataset.meta.features:
        raise ValueError(f"{root}: already has {STATE!r}")
    feature = {"dtype": "float32", "shape": [4], "names": ["x", "y", "cos", "sin"]}

    def goal_pose(row: dict, episode: int, frame: int) -> np.ndarray:
        return np.asarray(row[schema.GOAL_POSE], dtype=np.float32)

    add_features(dataset, {STATE: (goal_pose, feature)}, output_dir=output, repo_id=output_repo_id or repo_id)
    stats_path = Path(output) / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text())
    stats[STATE] = stats[schema.GOAL_POSE]
    stats_path.write_text(json.dumps(stats, indent=4))
    return Path(output)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", required=True, help="converted dataset folder")
    parser.add_argument("--repo-id", required=True, help="its repo id (e.g. local/gnm)")
    parser.add_argument("--output", required=True, help="new folder (must not exist)")
    parser.add_argument("--output-repo-id", default=None)
    args = parser.parse_args(argv)
    out = add_state_column(args.root, args.repo_id, args.output, args.output_repo_id)
    print(f"wrote {out} with {STATE} = {schema.GOAL_POSE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
