"""The docs keep up with the code: every command and option of `sweeploc --help` is in
docs/commands.md, and the examples of docs/python-api.md run as written."""

import re
import shutil

import pytest
from helpers import REPO

from sweeploc_cli.cli.main import cli

COMMANDS_MD = (REPO / "docs" / "commands.md").read_text()
# Options documented once for several commands, in their own section.
SHARED_SECTIONS = {"Simulation flags": ("simulate", "make-dataset"), "Stage choice": ("*",)}


def _sections(text: str) -> dict[str, str]:
    found = re.finditer(r"^## (.+?)\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    return {m.group(1).strip(): m.group(2) for m in found}


SECTIONS = _sections(COMMANDS_MD)


def _documented_in(command: str, option: str) -> bool:
    if option in SECTIONS.get(command, ""):
        return True
    for title, commands in SHARED_SECTIONS.items():
        text = next((body for head, body in SECTIONS.items() if head.startswith(title)), "")
        if ("*" in commands or command in commands) and option in text:
            return True
    return False


@pytest.mark.parametrize("name", sorted(cli.commands))
def test_every_command_and_option_is_in_commands_md(name):
    assert name in SECTIONS, f"docs/commands.md has no '## {name}' section"
    command = cli.commands[name]
    missing = [
        opt
        for param in command.params
        for opt in [*param.opts, *param.secondary_opts]
        if opt.startswith("--") and not _documented_in(name, opt)
    ]
    assert not missing, f"sweeploc {name}: {missing} not in its section of docs/commands.md"


def test_global_options_are_documented():
    text = SECTIONS["Global options"]
    for param in cli.params:
        for opt in param.opts:
            assert opt in text, opt


def test_settings_md_is_what_the_stages_declare():
    from helpers import run_cli

    result = run_cli("stages", "--markdown")
    assert result.returncode == 0, result.stderr
    assert (REPO / "docs" / "settings.md").read_text() == result.stdout, (
        "docs/settings.md is stale: run `sweeploc stages --markdown > docs/settings.md`"
    )


# -- docs/python-api.md ------------------------------------------------------------------------


def _python_blocks(path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


@pytest.fixture(scope="module")
def api_workspace(tmp_path_factory, sift_tiny_site, tiny_clip):
    """What the examples assume: a built site pack in my_site/ (a sift detector included), a
    simulated sweep in sweep/ and a data set of two sweeps in my_dataset/."""
    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sim.clip import SimParams
    from sweeploc_cli.sim.dataset_writer import make_dataset

    root = tmp_path_factory.mktemp("python-api")
    shutil.copytree(sift_tiny_site, root / "my_site")
    (root / "sweep").mkdir()
    for name in ("video.mp4", "compass.csv", "truth.json"):  # not what other tests ran there
        shutil.copy(tiny_clip / name, root / "sweep" / name)
    small = SimParams(size=(320, 240), duration_s=3.0, sweep_deg=300)
    make_dataset(load_site(root / "my_site"), root / "my_dataset", 2, seed=3, base=small)
    return root


def test_the_python_api_examples_run(api_workspace, monkeypatch):
    blocks = _python_blocks(REPO / "docs" / "python-api.md")
    assert len(blocks) >= 4
    monkeypatch.chdir(api_workspace)
    namespace: dict = {}
    for n, block in enumerate(blocks):
        try:
            exec(compile(block, f"python-api.md block {n + 1}", "exec"), namespace)  # noqa: S102
        except Exception as exc:  # noqa: BLE001 - name the block that broke
            raise AssertionError(f"docs/python-api.md block {n + 1} failed: {exc!r}") from exc
    assert (api_workspace / "plan.png").is_file()
    assert (api_workspace / "eval-my_dataset" / "report.json").is_file()
