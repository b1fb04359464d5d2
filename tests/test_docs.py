"""The README and docs/ say what the code does: generated tables are current, links resolve, commands run.

- docs/parameters.md's tables are what ``python -m fear_ros.config.reference`` writes now, and the
  generator knows every option dataclass each node declares.
- Every relative link (and ``#anchor``) in README.md and docs/*.md points at a file (and heading) that
  exists; the README stays a front page.
- Every command shown in a code block is real: ``fear-ros`` and ``python -m fear_ros.train`` lines
  parse with the real argument parsers, ``make`` targets, ``ros2 run`` executables and their ``-p``
  names, ``ros2 launch`` arguments, ``config/*.yaml`` files and parameter-file snippets exist as
  written; docs/cli.md lists every option; the installed ``fear-ros`` answers ``--help``; and the
  README's tour runs from a folder holding nothing but the shipped configs, writing the files it lists.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import os
import pkgutil
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import fear_ros.config
from fear_ros import cli, train
from fear_ros.config import ConfigError, parameter_file_from_dict, reference

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = sorted((REPO / "docs").glob("*.md"))
PAGES = [README, *DOCS]
README_MAX_LINES = 300

_FENCE = re.compile(r"^```(\w*)\s*$")
_LINK = re.compile(r"!?\[[^\]]*\]\(([^()\s]+)\)")
_INLINE_CODE = re.compile(r"`[^`]*`")
#: Stand-ins for the shell variables the docs' commands use.
_SHELL_VARIABLES = {"$(ros2 pkg prefix --share fear_ros)": "/opt/ros/share/fear_ros", "$CONFIG": "config/cartpole.yaml"}


def relative(path: Path) -> str:
    return str(path.relative_to(REPO))


def code_blocks(path: Path) -> list[tuple[str, str]]:
    """(language, text) of every fenced code block of a Markdown file."""
    blocks, language, lines = [], None, []
    for line in path.read_text(encoding="utf-8").splitlines():
        match = _FENCE.match(line.strip())
        if match and language is None:
            language, lines = match.group(1), []
        elif line.strip() == "```" and language is not None:
            blocks.append((language, "\n".join(lines)))
            language = None
        elif language is not None:
            lines.append(line)
    return blocks


def prose(path: Path) -> str:
    """The text outside code blocks and inline code (where links are links)."""
    kept, in_block = [], False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip().startswith("```"):
            in_block = not in_block
            continue
        if not in_block:
            kept.append(_INLINE_CODE.sub("", line))
    return "\n".join(kept)


def github_anchors(path: Path) -> set[str]:
    """The anchors GitHub gives a file's headings: lower case, punctuation dropped, spaces to hyphens."""
    anchors: set[str] = set()
    seen: dict[str, int] = {}
    in_block = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip().startswith("```"):
            in_block = not in_block
        match = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if in_block or not match:
            continue
        slug = re.sub(r"[^\w\- ]", "", match.group(1).strip().lower()).replace(" ", "-")
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        anchors.add(slug if count == 0 else f"{slug}-{count}")
    return anchors


def shell_commands() -> list[tuple[str, list[str]]]:
    """(where, argv) of every command line in the docs' shell code blocks, comments dropped."""
    commands = []
    for page in PAGES:
        for language, text in code_blocks(page):
            if language not in ("bash", "sh", "shell", ""):
                continue
            for line in text.replace("\\\n", " ").splitlines():
                for name, value in _SHELL_VARIABLES.items():
                    line = line.replace(name, value)
                try:
                    argv = shlex.split(line, comments=True)
                except ValueError:
                    continue
                if argv:
                    commands.append((f"{relative(page)}: {line.strip()}", argv))
    return commands


def strip_program(argv: list[str]) -> tuple[str, list[str]] | None:
    """('fear-ros' or 'train', arguments) when ``argv`` runs one of the project's commands."""
    head = Path(argv[0]).name
    if head == "fear-ros":
        if argv[1:2] == ["train"]:
            return "train", argv[2:]
        return "fear-ros", argv[1:]
    if head.startswith("python") and argv[1:3] == ["-m", "fear_ros.train"]:
        return "train", argv[3:]
    if head.startswith("python") and argv[1:3] == ["-m", "fear_ros.cli"]:
        return "fear-ros", argv[3:]
    return None


# --- generated tables ---------------------------------------------------------------------------


def test_parameter_tables_are_what_the_generator_writes():
    path = REPO / reference.DOCS_PATH
    text = path.read_text(encoding="utf-8")
    assert reference.updated(text) == text, (
        f"{reference.DOCS_PATH} differs from the option dataclasses in fear_ros/config; "
        f"regenerate it: {reference.REGENERATE_COMMAND}"
    )


def test_the_generator_knows_what_every_node_declares():
    declared = {}
    for source in sorted((REPO / "fear_ros" / "nodes").glob("*_node.py")):
        text = source.read_text(encoding="utf-8")
        # declare_experiment(Section, Options) declares CommonConfig, Section and Options, in that order.
        names = [
            name for pair in re.findall(r"declare_experiment\((\w+), (\w+)\)", text) for name in ("CommonConfig", *pair)
        ]
        names += re.findall(r"declare_config\(self, (\w+)\)", text)
        if names:
            declared[source.stem] = names
    expected = {node: [cls.__name__ for cls in classes] for node, classes in reference.NODE_PARAMETERS.items()}
    assert declared == expected, "update fear_ros/config/reference.py's NODE_PARAMETERS (and add a table)"
    tabled = {table.cls for table in reference.TABLES}
    for classes in reference.NODE_PARAMETERS.values():
        assert set(classes) <= tabled


def test_every_option_dataclass_has_a_table():
    tabled = {table.cls for table in reference.TABLES}
    covered = tabled | {base for cls in tabled for base in cls.__mro__}  # a base's fields show in its subclasses
    missing = []
    for module_info in pkgutil.iter_modules(fear_ros.config.__path__):
        module = importlib.import_module(f"fear_ros.config.{module_info.name}")
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ != module.__name__ or not dataclasses.is_dataclass(cls):
                continue
            fields = dataclasses.fields(cls)
            if fields and all("help" in f.metadata for f in fields) and cls not in covered:
                missing.append(f"{cls.__module__}.{cls.__name__}")
    assert not missing, f"option dataclasses without a table in fear_ros/config/reference.py: {missing}"


# --- the pages themselves -----------------------------------------------------------------------


def test_the_readme_is_a_front_page():
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines < README_MAX_LINES, f"README.md has {lines} lines; move reference material into docs/"
    body = README.read_text(encoding="utf-8")
    assert "make run" in body and "make test" in body
    assert re.search(r"!\[[^\]]*\]\([^)]+\.png\)", body), "the tour's curves picture is gone"


@pytest.mark.parametrize("page", PAGES, ids=relative)
def test_relative_links_resolve(page):
    broken = []
    for target in _LINK.findall(prose(page)):
        if re.match(r"^[a-z]+:", target):  # https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        destination = (page.parent / path_part).resolve() if path_part else page
        if not destination.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and destination.suffix == ".md" and anchor not in github_anchors(destination):
            broken.append(f"{target} (no heading gives #{anchor})")
    assert not broken, f"{relative(page)}: broken links {broken}"


# --- the commands the pages show ------------------------------------------------------------------


def test_every_fear_ros_command_shown_parses():
    parsers = {"fear-ros": cli.build_parser, "train": train.build_parser}
    seen = 0
    for where, argv in shell_commands():
        program = strip_program(argv)
        if program is None:
            continue
        name, arguments = program
        try:
            parsers[name]().parse_args(arguments)
        except SystemExit as err:
            pytest.fail(f"{where}\n  does not parse (exit {err.code}); check `{name} --help`")
        seen += 1
    assert seen >= 15, f"only {seen} fear-ros commands found in the docs' code blocks"


def test_make_targets_shown_exist():
    targets = set(re.findall(r"^([a-z][\w-]*):", (REPO / "Makefile").read_text(), re.MULTILINE))
    shown = {argv[1] for _, argv in shell_commands() if argv[0] == "make" and len(argv) > 1}
    shown |= set(re.findall(r"`make ([a-z][\w-]*)", "\n".join(p.read_text(encoding="utf-8") for p in PAGES)))
    assert {"run", "test", "docs"} <= shown
    assert shown <= targets, f"make targets shown but not in the Makefile: {sorted(shown - targets)}"


_ENTRY_POINT = re.compile(r"^[\w-]+ = [\w.]+:\w+$")


def _console_scripts() -> set[str]:
    tree = ast.parse((REPO / "setup.py").read_text())
    return {
        node.value.split("=")[0].strip()
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and re.match(r"^[\w-]+ = [\w.]+:\w+$", node.value)
    }


def test_ros2_run_lines_name_real_executables_and_parameters():
    executables = _console_scripts()
    checked = 0
    for where, argv in shell_commands():
        if argv[:3] != ["ros2", "run", "fear_ros"]:
            continue
        executable = argv[3]
        assert executable in executables, f"{where}: no executable {executable!r} in setup.py"
        declared = {f.name for cls in reference.NODE_PARAMETERS[executable] for f in dataclasses.fields(cls)}
        for i, word in enumerate(argv):
            if word == "-p":
                name = argv[i + 1].split(":=")[0]
                assert name in declared, f"{where}: {executable} declares no parameter {name!r}"
        checked += 1
    assert checked >= 5


def test_ros2_launch_lines_use_real_arguments():
    launch_file = REPO / "launch" / "fear_pipeline.launch.py"
    tree = ast.parse(launch_file.read_text())
    arguments = next(
        {key.value for key in node.value.keys}
        for node in ast.walk(tree)
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == "ARGUMENTS"
    )
    checked = 0
    for where, argv in shell_commands():
        if argv[:2] != ["ros2", "launch"]:
            continue
        assert argv[2:4] == ["fear_ros", launch_file.name], where
        for word in argv[4:]:
            if ":=" in word:
                assert word.split(":=")[0] in arguments, f"{where}: the launch file has no argument {word!r}"
            else:
                assert word == "--show-args", where
        checked += 1
    assert checked >= 3


def test_config_files_shown_exist():
    text = "\n".join(block for page in PAGES for _, block in code_blocks(page))
    text += "\n".join(p.read_text(encoding="utf-8") for p in PAGES)
    shown = set(re.findall(r"\bconfig/(\w+\.yaml)", text))
    assert "adventure_seeker.yaml" in shown
    missing = sorted(name for name in shown if not (REPO / "config" / name).exists())
    assert not missing, f"config files the docs name but the repository lacks: {missing}"


def test_parameter_file_snippets_are_valid():
    checked = 0
    for page in PAGES:
        for language, text in code_blocks(page):
            if language != "yaml" or "ros__parameters" not in text:
                continue
            try:
                parameter_file_from_dict(yaml.safe_load(text))
            except ConfigError as err:
                pytest.fail(f"{relative(page)}: a parameter-file snippet is rejected: {err}\n{text}")
            checked += 1
    assert checked >= 3


def _subcommands() -> dict[str, object]:
    action = next(a for a in cli.build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    return dict(action.choices)


def test_cli_page_lists_every_option():
    page = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    parsers = {name: sub for name, sub in _subcommands().items() if name != "train"}
    parsers["train"] = train.build_parser()
    missing = []
    for name, parser in parsers.items():
        assert f"`fear-ros {name}`" in page, f"docs/cli.md has no section for fear-ros {name}"
        for action in parser._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help") and f"`{option}" not in page:
                    missing.append(f"fear-ros {name} {option}")
    assert not missing, f"docs/cli.md does not list: {missing}"


def test_the_installed_command_answers_help():
    executable = Path(sys.executable).with_name("fear-ros")
    command = [str(executable)] if executable.exists() else [sys.executable, "-m", "fear_ros.cli"]
    for sub in ["", *_subcommands()]:
        result = subprocess.run(
            [*command, *([sub] if sub else []), "--help"], capture_output=True, text=True, timeout=60
        )
        assert result.returncode == 0 and "usage:" in result.stdout, f"fear-ros {sub} --help: {result.stderr[-2000:]}"


@pytest.mark.slow
def test_the_readme_tour_runs_from_a_fresh_folder(tmp_path, ros_env):
    """``fear-ros launch config/adventure_seeker.yaml`` (``make run``) from a folder with only config/."""
    shutil.copytree(REPO / "config", tmp_path / "config")
    tour = README.read_text(encoding="utf-8").split("## A five-minute tour", 1)[1]
    listed = re.findall(r"^\| `([^|]+)` \|", tour, re.MULTILINE)
    files = [name.strip("` ") for cell in listed for name in cell.split(",")]
    assert "curves.png" in files and "summary.json" in files
    env = {**ros_env, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), ros_env.get("PYTHONPATH")]))}
    command = [sys.executable, "-m", "fear_ros.cli", "launch", "config/adventure_seeker.yaml", "--steps", "300"]
    result = subprocess.run(
        [*command, "--no-progress"], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    out = tmp_path / "runs" / "adventure_seeker"  # the config's output_dir, relative to where it ran
    missing = [name for name in files if not (out / name).exists()]
    assert not missing, f"the README's tour lists files the run did not write: {missing}\n{output[-2000:]}"
