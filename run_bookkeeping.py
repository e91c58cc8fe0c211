"""Run bookkeeping that both training scripts share: what a long run needs and the algorithm
does not.  Nothing here is an equation of the paper or a hyperparameter; the scripts hold all of
those, so every line of the algorithm stays readable in one file.  This module never imports a
training script: whatever it needs from one is handed to it."""

import os
import subprocess


def code_version(path: str = __file__) -> dict:
    """The git commit of the code at ``path`` and whether its tracked files differ from that
    commit (``git_dirty``).  A run records this in its run_config.json, so that every result can
    be traced to the code that produced it.  Both are None outside a git checkout."""
    here = os.path.dirname(os.path.abspath(path))
    unknown = {"git_commit": None, "git_dirty": None}
    try:
        head = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=30)
        if head.returncode != 0:
            return unknown
        status = subprocess.run(["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return unknown
    return {"git_commit": head.stdout.strip(), "git_dirty": bool(status.stdout.strip()) if status.returncode == 0 else None}
