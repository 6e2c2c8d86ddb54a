"""Where a result comes from: the commit of the code that produced it, and the machine it ran on (the same code
trains to other weights on another CPU or thread count: BLAS kernels sum in another order)."""
import platform
import subprocess

from detic_memory.paths import PROJECT_ROOT

__all__ = ["git_commit", "machine"]


def git_commit(root: str = PROJECT_ROOT) -> str:
    """The commit the code runs at (``-dirty`` when tracked files differ from it, other than the files the
    harness itself writes: ``docs/results*`` and the README, whose results tables it regenerates), or ``unknown``."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)docs/results", ":(exclude)docs/results.md", ":(exclude)README.md"],
                               cwd=root, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")


def machine() -> dict:
    """The CPU (its model name, and the vector instruction set torch's CPU kernels dispatch to: ``AVX512``,
    ``AVX2``, ...; two CPUs of one model name may differ in it, and it decides the kernels' summation order), the
    number of torch's threads, torch's version and the CUDA device if one is used."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        if names:
            cpu = names[0]
    except OSError:
        pass
    info = {"cpu": cpu, "cpu_capability": torch.backends.cpu.get_cpu_capability(), "threads": torch.get_num_threads(),
            "torch": torch.__version__}
    if torch.cuda.is_available():
        info["cuda_device"] = torch.cuda.get_device_name(0)
    return info
