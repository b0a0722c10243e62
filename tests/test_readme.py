"""The README's commands: the test command is what CI runs, and every `kust ...` command it shows exists."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _two_commands():
    section = README.split("## The two commands", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)\n```", section, re.S)
    assert len(blocks) == 2, blocks
    return blocks[0].strip(), blocks[1].strip()


def test_ci_runs_the_readme_test_command():
    _, test_cmd = _two_commands()
    ci = (ROOT / ".ci" / "run").read_text()
    assert test_cmd in ci.splitlines(), f"{test_cmd!r} is not a line of .ci/run"


def test_main_command_sets_up_and_runs_kust_run():
    main_cmd, _ = _two_commands()
    assert main_cmd.startswith("python3 -m venv .venv && .venv/bin/pip install")
    assert main_cmd.split("&&")[-1].split()[0] == ".venv/bin/kust"


def test_every_kust_command_in_the_readme_exists():
    shown = set()
    for block in re.findall(r"```bash\n(.*?)\n```", README, re.S):
        for line in block.splitlines():
            for part in line.split("&&"):
                words = shlex.split(part.split("#")[0])
                if words and words[0].endswith("kust"):
                    shown.add(tuple(w for w in words[1:3] if not w.startswith("-"))[:2])
    for row in re.findall(r"^\| `kust ([a-z]+)(?: ([a-z]+))?", README, re.M):
        shown.add(tuple(w for w in row if w))
    assert len(shown) >= 8
    for cmd in sorted(shown):
        words = list(cmd)
        res = subprocess.run([sys.executable, "-m", "kust", *words, "--help"], capture_output=True, text=True, timeout=120)
        if res.returncode != 0 and len(words) == 2:  # the second word was an argument, not a sub-command
            res = subprocess.run([sys.executable, "-m", "kust", words[0], "--help"], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, f"kust {' '.join(words)} --help: {res.stderr}"
