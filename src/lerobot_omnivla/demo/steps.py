"""Running this environment's console scripts as logged steps (the demo and the benchmarks share them)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path


def console_script(name: str) -> str:
    """A console script of this environment (the venv's bin folder, beside this interpreter)."""
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else name


def run_logged(command: list[str], log: Path) -> float:
    """Run a CLI offline with its output in `log`; returns its wall time (s). Fails with the log's tail."""
    print("$ " + " ".join(command), flush=True)
    start = time.perf_counter()
    with open(log, "w") as stream:
        result = subprocess.run(command, stdout=stream, stderr=subprocess.STDOUT,
                                env={**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"})
    if result.returncode != 0:
        tail = "\n".join(log.read_text().splitlines()[-30:])
        raise SystemExit(f"command failed ({result.returncode}); last lines of {log}:\n{tail}")
    return time.perf_counter() - start


def sim_eval_command(checkpoint: Path, output_dir: Path, modalities: list[str], image_size: int, max_steps: int,
                     episodes: int, seed: int, extra: list[str] = ()) -> list[str]:
    """`lerobot-eval` of a checkpoint in the closed-loop MiniWorld env, one episode at a time."""
    return [console_script("lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu",
            "--env.type=omnivla_miniworld", f"--env.modalities=[{','.join(modalities)}]",
            f"--env.image_size=[{image_size},{image_size}]", f"--env.max_steps={max_steps}",
            f"--eval.n_episodes={episodes}", "--eval.batch_size=1", f"--seed={seed}", f"--output_dir={output_dir}",
            *extra]
