"""The README stays small and true: under 150 lines, every link and picture inside the
repository, a light picture for every task, tour commands whose flags exist, and the
pretrained policies' figures as `kinbi pretrained list` prints them."""

import contextlib
import io
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from kinbi.cli import main

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
TEXT = README.read_text()
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
MAX_IMAGE_BYTES = 60_000


def _cli_output(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            assert main(argv) == 0
        except SystemExit as exc:  # --help exits
            assert exc.code == 0
    return out.getvalue()


def test_readme_is_short_and_keeps_the_two_commands():
    assert len(TEXT.splitlines()) < 150
    makefile = (ROOT / "Makefile").read_text()
    for target in ("demo", "test"):
        assert re.search(rf"^{target}: ", makefile, flags=re.M), target
        assert re.search(rf"^make {target} +# ", TEXT, flags=re.M), target


def test_every_link_and_picture_lies_inside_the_repository():
    targets = [t for t in LINK.findall(TEXT) if not re.match(r"https?://", t)]
    assert len(targets) > 20
    for target in targets:
        path = (ROOT / target.split("#")[0]).resolve()
        assert path.is_relative_to(ROOT) and ".." not in target, target
        assert path.is_file(), f"README links to {target}, which does not exist"


def test_every_task_has_a_small_picture_in_the_gallery():
    tasks = json.loads(subprocess.run(  # a fresh process: no task registered by other tests
        [sys.executable, "-c", "import json; from kinbi.tasks import list_tasks; "
                               "print(json.dumps(list_tasks()))"],
        capture_output=True, text=True, check=True, cwd=ROOT).stdout)
    assert len(tasks) >= 10
    for task in tasks:
        assert f"(docs/img/tasks/{task}.jpg)" in TEXT, f"no gallery picture of {task}"
        with Image.open(ROOT / "docs" / "img" / "tasks" / f"{task}.jpg") as image:
            assert image.size == (320, 240), task
    for target in LINK.findall(TEXT):
        if target.endswith((".jpg", ".png")):
            assert (ROOT / target).stat().st_size < MAX_IMAGE_BYTES, target


def _tour_commands() -> list[list[str]]:
    return [line[len("$ kinbi "):].split() for line in TEXT.splitlines()
            if line.startswith("$ kinbi ")]


def test_the_tour_covers_collect_train_eval_and_view():
    commands = {argv[0] for argv in _tour_commands()}
    assert {"collect", "train", "eval", "pretrained"} <= commands
    assert "kinbi view --checkpoint" in TEXT


@pytest.mark.parametrize("argv", _tour_commands(), ids=lambda a: " ".join(a[:2]))
def test_tour_commands_use_options_their_command_has(argv):
    words = [w for w in argv if not w.startswith("-")]
    command = words[:2] if argv[0] in ("dataset", "pretrained") else words[:1]
    usage = _cli_output([*command, "--help"])
    for flag in (w.split("=")[0] for w in argv if w.startswith("--")):
        assert flag in usage, f"kinbi {' '.join(command)} has no {flag}"


def test_the_pretrained_figures_are_what_kinbi_pretrained_list_prints():
    printed = _cli_output(["pretrained", "list"]).strip().splitlines()
    assert printed
    for line in printed:
        assert line in TEXT, f"README's pretrained list is stale: {line!r}"
    assert "50/50" in TEXT and "pretrained:actionflow-lift" in TEXT
