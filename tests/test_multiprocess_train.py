"""`accelerate launch` (LeRobot's multi-GPU path) of `lerobot-train` and `omnivla-train` with the omnivla
policy: 2 CPU processes, gloo DDP, a few steps. Masked goal branches leave some parameters without a
gradient on a step; LeRobot builds DDP with find_unused_parameters=True, and the frozen text tower has
requires_grad=False, so DDP must neither hang nor fail. LeRobot all-reduces one meter per key of the
policy's log dict at every log step, so the key set must not depend on the batch (it once did: per-modality
keys of the modalities present made the ranks' reductions differ, and the mixture run hung)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from dataset_converters import gnm
from tests.gnm_fixture import write_gnm_fixture
from tests.policy_helpers import tiny_clip

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ddp")
    fx = write_gnm_fixture(tmp / "raw", T=8, image_size=(80, 60))
    gnm.convert(fx.recon, "recon", "local/recon", tmp / "recon", image_size=(64, 64), progress=False)
    gnm.convert(fx.tartan, "tartan_drive", "local/tartan", tmp / "tartan", image_size=(64, 64), progress=False)
    return tmp, tiny_clip(tmp / "clip")


def _launch(target: list[str], args: list[str], cwd: Path, port: int) -> str:
    # No GPU: --multi_gpu selects the torchrun launcher (--cpu alone would need mpirun); LeRobot then builds
    # Accelerator(cpu=True) from --policy.device=cpu, which gives MULTI_CPU with the gloo backend.
    cmd = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
           "--mixed_precision", "no", "--dynamo_backend", "no", "--main_process_port", str(port), *target, *args]
    # Own process group: a hung DDP rank must not outlive the test (accelerate's launcher does not
    # reap its ranks when it is killed).
    proc = subprocess.Popen(cmd, cwd=cwd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        log, _ = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        log, _ = proc.communicate()
        raise AssertionError(f"accelerate launch hung for 300 s: {log[-4000:]}") from None
    assert proc.returncode == 0, log[-6000:]
    return log


def _policy_args(clip: Path, out: Path) -> list[str]:
    return ["--policy.type=omnivla", "--policy.edge.preset=small", "--policy.pretrained_backbones=false",
            f"--policy.edge.text_encoder={clip}", "--policy.device=cpu", "--policy.push_to_hub=false",
            "--dataset.video_backend=pyav", "--wandb.enable=false", "--steps=2", "--save_freq=2", "--log_freq=1",
            "--batch_size=2", "--num_workers=0", f"--output_dir={out}"]


def test_accelerate_two_processes_lerobot_train(setup):
    tmp, clip = setup
    log = _launch([str(BIN / "lerobot-train")],
                  ["--dataset.repo_id=local/recon", f"--dataset.root={tmp / 'recon'}", *_policy_args(clip, tmp / "a")],
                  tmp, 29611)
    assert "2 x 2 = 4" in log, log[-3000:]  # "Effective batch size: 2 x 2 = 4" (2 processes)
    state = tmp / "a" / "checkpoints" / "last" / "training_state" / "training_step.json"
    assert json.loads(state.read_text())["step"] == 2 and json.loads(state.read_text())["num_processes"] == 2


def test_accelerate_two_processes_omnivla_train_on_a_mixture(setup):
    tmp, clip = setup
    mixture = tmp / "mixture.yaml"
    mixture.write_text(f"datasets:\n  - {{repo_id: local/recon, root: {tmp / 'recon'}, weight: 4}}\n"
                       f"  - {{repo_id: local/tartan, root: {tmp / 'tartan'}, weight: 1}}\n")
    log = _launch(["-m", "lerobot_omnivla.train_mixture"],
                  [f"--mixture.config={mixture}", *_policy_args(clip, tmp / "m")],
                  tmp, 29612)
    assert "mixture of 2 datasets" in log and "2 x 2 = 4" in log, log[-3000:]
    state = tmp / "m" / "checkpoints" / "last" / "training_state" / "training_step.json"
    assert json.loads(state.read_text())["step"] == 2 and json.loads(state.read_text())["num_processes"] == 2
