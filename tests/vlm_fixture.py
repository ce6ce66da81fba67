"""A converted GNM fixture, a tiny random SmolVLM and a 3-step VLM-backbone `lerobot-train` run, built once
per pytest session (the backbone, LoRA and SmolVLA tests share them). Not a pytest file."""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from dataset_converters import gnm
from lerobot_omnivla.policy.vlm.tiny import write_tiny_smolvlm
from tests.gnm_fixture import write_gnm_fixture

BIN = Path(sys.executable).parent
# One intra-op thread per subprocess: the CI machine has 2 cores shared with other jobs.
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
REPO_ID = "local/gnm_recon_vlm"


def run_tool(tool: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """Run a LeRobot entry point of this venv; fail with the tail of its output."""
    result = subprocess.run([str(BIN / tool), *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-6000:]
    return result


@functools.lru_cache(maxsize=1)
def converted_dataset() -> tuple[Path, Path]:
    """(temporary folder, GNM fixture converted at 64x64)."""
    tmp = Path(tempfile.mkdtemp(prefix="omnivla_vlm_"))
    atexit.register(shutil.rmtree, tmp, True)
    fixture = write_gnm_fixture(tmp / "raw", T=12)
    dataset = tmp / "dataset"
    result = gnm.convert(fixture.recon, "recon", REPO_ID, dataset, split="all", image_size=(64, 64), progress=False)
    assert result.converted >= 2
    return tmp, dataset


@functools.lru_cache(maxsize=1)
def tiny_vlm() -> Path:
    """A tiny random SmolVLM folder (model, tokenizer, processor)."""
    tmp, _ = converted_dataset()
    return write_tiny_smolvlm(tmp / "tiny_smolvlm")


@functools.lru_cache(maxsize=1)
def trained_vlm() -> dict:
    """3 steps of `lerobot-train --policy.backbone=vlm` on the fixture; the tiny VLM folder is a throwaway
    copy, removed afterwards, so that everything later must come from the checkpoint alone."""
    tmp, dataset = converted_dataset()
    source = tmp / "vlm_source"
    shutil.copytree(tiny_vlm(), source)
    output = tmp / "vlm_run"
    run = run_tool(
        "lerobot-train", "--policy.type=omnivla", "--policy.backbone=vlm", f"--policy.vlm.model_name={source}",
        "--policy.vlm.load_vlm_weights=false", f"--dataset.repo_id={REPO_ID}", f"--dataset.root={dataset}",
        "--dataset.video_backend=pyav", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
        "--steps=3", "--save_freq=3", "--log_freq=1", "--batch_size=4", "--num_workers=0",
        f"--output_dir={output}", cwd=tmp)
    shutil.rmtree(source)
    checkpoint = output / "checkpoints" / "last" / "pretrained_model"
    return {"tmp": tmp, "dataset": dataset, "checkpoint": checkpoint, "log": run.stdout + run.stderr}
