"""Where a result comes from: the commit of the code that produced it."""
import subprocess

from detic_memory.paths import PROJECT_ROOT

__all__ = ["git_commit"]


def git_commit(root: str = PROJECT_ROOT) -> str:
    """The commit the code runs at (``-dirty`` when tracked files differ from it, other than the results the
    harness itself writes, ``docs/results*``), or ``unknown``."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)docs/results", ":(exclude)docs/results.md"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")
