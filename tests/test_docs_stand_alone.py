"""The repository stands on its own: no comment, docstring or README line points to a document
that the repository does not contain."""

import os
import re
import subprocess

from helpers import ROOT

# files of other projects that the text names on purpose (the CleanRL model, package assets)
EXTERNAL = {
    "sac_continuous_action.py",
    "push.xml",
    "pick_and_place.xml",
    "MUJOCO_LOG.TXT",
    "conftest.py",
    "ablation.md",
    "auxiliary-ratio.md",
}  # the last one is written by benchmarks/reproduce.py --plot


def tracked_files():
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [f for f in out.splitlines() if f.endswith((".py", ".md", ".txt", ".toml", ".cfg", ".ini")) or "/" not in f]


def test_no_reference_to_a_missing_document():
    files = tracked_files()
    names = {os.path.basename(f) for f in files} | set(files)
    bad = []
    for f in files:
        if not f.endswith((".py", ".md")) or f == "tests/test_docs_stand_alone.py":
            continue
        text = open(os.path.join(ROOT, f), encoding="utf-8").read()
        for i, line in enumerate(text.splitlines(), 1):
            if re.search(r"spec[ /](training_loop|envs|c_learning)|§|shared/", line):
                bad.append(f"{f}:{i}: {line.strip()}")
            for ref in re.findall(r"[\w./-]+\.(?:md|py|txt)\b", line):
                ref = ref.strip("./")
                if ref not in names and os.path.basename(ref) not in names | EXTERNAL and not ref.startswith("runs"):
                    bad.append(f"{f}:{i}: {ref}")
    assert not bad, "\n".join(bad)
