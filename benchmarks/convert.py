"""Conversion throughput: frames/s and peak memory per converter, `--workers 1,2` scaling (datatrove's
LocalPipelineExecutor) and the wall time of the full 9,500-hour mixture on a cluster, as arithmetic.

    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/convert.py --workers 1,2 [--trajectories 8] [--frames 120]
        [--image-size 224x224] [--sources gnm,lelan,bdd,frodobots]

Prints one JSON object. GNM runs in-process per worker count (fresh output each time); the other
converters come from their own benchmark modules (`benchmarks/convert_<source>.py`, `run(workdir)`).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from dataset_converters import gnm  # noqa: E402
from dataset_converters.common.images import parse_image_size  # noqa: E402
from dataset_converters.common.parallel import Execution, use_execution  # noqa: E402
from tests.gnm_fixture import write_gnm_fixture  # noqa: E402

MIXTURE_HOURS = 9500.0  # the paper's mixture, BDD-V alone 8,680 h
STEP_RATE_HZ = 3.0  # frames per second of converted data (BDD-V and FrodoBots 3 Hz dominate; GNM 4, LeLaN 2)
NODES, CORES_PER_NODE = 32, 64


def _peak_mib() -> dict:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # the worker processes (max of any)
    return {"peak_rss_mib": round(own, 1), "peak_child_rss_mib": round(children, 1)}


def _cpu_seconds() -> float:
    """User + system CPU time of this process (its encoder threads included) and of its reaped workers."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def gnm_scaling(tmp: Path, workers: list[int], trajectories: int, frames: int, image_size, shard_size: int) -> dict:
    fx = write_gnm_fixture(tmp / "raw", T=frames, extra_trajectories=trajectories)
    runs = []
    for w in workers:
        out = tmp / f"out_w{w}"
        t0, cpu0 = time.perf_counter(), _cpu_seconds()
        # The converter's summary line goes to stderr: stdout is this benchmark's JSON only.
        with use_execution(Execution(workers=w)), contextlib.redirect_stdout(sys.stderr):
            res = gnm.convert(fx.recon, "recon", "bench/gnm", out, image_size=image_size, shard_size=shard_size,
                              progress=False)
        dt, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
        # cores_busy: one worker already keeps ~1.5 cores busy (libx264's frame threads, LeRobot's image
        # statistics), which is why 2 workers cannot double the rate on a 2-core machine.
        runs.append({"workers": w, "frames": res.frames, "episodes": res.converted, "seconds": round(dt, 2),
                     "frames_per_second": round(res.frames / dt, 2), "cpu_seconds": round(cpu, 1),
                     "cores_busy": round(cpu / dt, 2), "frames_per_cpu_second": round(res.frames / cpu, 2),
                     **_peak_mib()})
    base = runs[0]["frames_per_second"]
    for r in runs:
        r["speedup_vs_first"] = round(r["frames_per_second"] / base, 2)
    return {"converter": "gnm", "image_size": list(image_size), "shard_size": shard_size, "runs": runs}


def cluster_estimate(per_core_fps: float) -> dict:
    """Wall time of the whole mixture on a cluster, from frames per CPU-second (one core per shard task)."""
    frames = MIXTURE_HOURS * 3600 * STEP_RATE_HZ
    cores = NODES * CORES_PER_NODE
    hours = frames / (per_core_fps * cores) / 3600
    return {
        "frames": frames, "cores": cores, "per_core_frames_per_second": round(per_core_fps, 2),
        "wall_hours": round(hours, 2),
        "arithmetic": (f"{MIXTURE_HOURS:.0f} h x 3600 s/h x {STEP_RATE_HZ:g} frames/s = {frames:.3g} frames; "
                       f"{NODES} nodes x {CORES_PER_NODE} cores = {cores} cores; {frames:.3g} / "
                       f"({per_core_fps:.2f} frames per CPU-second x {cores} cores) = {frames / (per_core_fps * cores):.0f} s "
                       f"= {hours:.2f} h"),
        "assumptions": [
            "one shard task per core (--executor slurm --cpus-per-task 1), perfectly balanced shards, and the "
            "per-core rate measured here (GNM JPEG input) holds for every source; BDD-V/FrodoBots decode video "
            "first and are slower per frame (see their per-converter figures)",
            "raw data already on a shared filesystem that keeps up (no download time counted)",
            "the final aggregate_datasets merge (copying files, not re-encoding) and the Hub upload are not counted",
            f"converted data at {STEP_RATE_HZ:g} frames/s on average over the mixture"],
    }


def other_converters(tmp: Path, sources: list[str]) -> dict:
    out = {}
    for name in sources:
        try:
            module = importlib.import_module(f"benchmarks.convert_{name}")
        except ModuleNotFoundError as e:
            out[name] = {"error": f"no benchmark module: {e}"}
            continue
        work = tmp / name
        work.mkdir()
        out[name] = module.run(work)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    ap.add_argument("--trajectories", type=int, default=8)
    ap.add_argument("--frames", type=int, default=120, help="frames per trajectory")
    ap.add_argument("--image-size", type=parse_image_size, default=(224, 224))
    ap.add_argument("--shard-size", type=int, default=2, help="episodes per shard")
    ap.add_argument("--sources", default="", help="also run these converters' benchmarks: lelan,bdd,frodobots")
    args = ap.parse_args()
    workers = [int(w) for w in args.workers.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        scaling = gnm_scaling(Path(tmp), workers, args.trajectories, args.frames, args.image_size, args.shard_size)
        others = other_converters(Path(tmp), [s for s in args.sources.split(",") if s])
    # The cluster runs sharded: take the rate of the most workers measured, with its per-process start-up,
    # per-shard dataset writing and final merge (lower than one in-process worker's).
    per_core = scaling["runs"][-1]["frames_per_cpu_second"]
    print(json.dumps({
        "gnm_scaling": scaling, "speedup_2_workers": next((r["speedup_vs_first"] for r in scaling["runs"]
                                                            if r["workers"] == 2), None),
        "cluster_estimate_9500h": cluster_estimate(per_core), "converters": others,
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "load_average_after": [round(x, 2) for x in os.getloadavg()]},
    }, indent=1))


if __name__ == "__main__":
    main()
