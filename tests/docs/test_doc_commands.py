"""Every shell command the docs show is checked against the code, without running the job.

Where: the fenced ``bash``, ``sh``, ``shell`` and ``console`` blocks of ``README.md``, ``docs/*.md`` and
``weights/README.md``. In a ``console`` block only the ``$ `` lines are commands (the rest is their
output); in the others every line is, a trailing ``\\`` joining it with the next. ``&&``, ``||``,
``;`` and ``|`` split a line into commands, ``#`` starts a comment, redirections (``> exp.json``) are
dropped, and ``NAME=value`` before a command and ``nice [-n N]`` are stripped. A synopsis's optional
part, ``[--flag …]``, is checked as given (brackets dropped). Each command is one test, named
``DOC:LINE`` (``DOC:LINE#2`` for the second command of a line), so a failure names the line of the
doc.

What a command is checked for (nothing here trains, predicts or starts a server):

* ``ucfnet VERB …``: ``ucfnet.cli.build_parser().parse_args`` (a renamed or missing flag, a value
  the CLI refuses), the CLI's own input rule (``infer``: one pair or ``--dataset``), the options of
  a ``--dataset`` spec (``?scale=``), and a ``--checkpoint`` under ``weights/`` must exist.
* ``dvc …``: DVC's own argument parser. ``dvc repro`` / ``dvc exp run``: every stage target is a
  stage of ``dvc.yaml`` (``predict@r1`` for a ``foreach``), and the params in effect validate with
  ``ucfnet.config.load_params`` after each ``-S`` override is applied as DVC applies it
  (``dvc.utils.hydra.apply_overrides``, on a copy; every combination of a sweep): an unknown key, a
  moved key or a value the schema refuses fails. The params in effect are ``params.yaml``, or the
  profile an earlier ``cp params/X.yaml params.yaml`` of the same block copied there. After
  ``dvc exp apply NAME`` the overrides are checked on the current params (an experiment's own
  params are not in the repository).
* ``python -m MODULE …`` and ``python path/X.py …``: the module or script exists and its argparse
  accepts the arguments: it runs in a subprocess with ``ArgumentParser.parse_args`` made to stop
  the program right after parsing, in a scratch folder holding copies of ``dvc.yaml``, ``params.yaml`` and
  ``prefect.yaml``, links to the repository paths the command names, and empty stand-ins for the
  ones an earlier step writes (``runs/iterate/model.pt``). ``python -m pytest`` / ``pytest``: the
  test paths exist.
* ``bash scripts/ucfnet-env.sh VERB …``: the script exists, its ``case`` handles VERB, and the rest
  is checked as ``dvc repro …`` (``repro``) or ``pytest …`` (``test``). ``bash
  scripts/campaign_gpu_burst.sh [FLAG]``: FLAG is one the script tests its first argument for.
* ``prefect …`` (cyclopts) and ``dask …`` (click): the CLI's parser resolves the command and its
  options. ``torchrun … -m MODULE``: torch's ``torchrun`` parser, and the module exists.
  ``pip install -e ".[EXTRA]"``: the extra is in ``pyproject.toml``.
* Effects, on every command: a dataset spec (``--dataset``, and every spec of the params in effect:
  ``targets``, ``evaluate.targets``, ``pretrain.dataset``, ``area_net.dataset``, ``mono.dataset``)
  names a layout or a built-in dataset of ``ucfnet/data/specs.py`` (a misspelled
  ``middlebury-motorcyle`` fails). A relative path a command names under one of the repository's
  top-level folders (``runs/``, ``weights/``, ``data/`` …) is in the repository, or is produced by a
  stage of ``dvc.yaml`` (its outs, metrics and plots, or inside them), or is written by the command
  itself or an earlier one of its block (``--out``, ``--out-dir``, ``--json``, ``-o``, ``cp``'s target,
  ``mkdir``); a path elsewhere (``left.png``, ``out/``, ``/data/SceneFlow``) is the reader's own, and so is a
  ``data/`` folder no stage writes into (``data/inbox``, ``data/cfnet/sceneflow.ckpt``).
* Shell plumbing is not this project's interface and is skipped by rule: ``.``/``source``,
  ``cd``, ``cp`` (but see the profile above), ``mkdir``, ``sleep``, ``export``/``NAME=value`` (the
  value is substituted for ``$NAME`` in the block's later commands), ``git``, ``grep``.

Abbreviated flags are refused by the ``ucfnet`` and the ``python`` checks (argparse would take
``--prec`` for ``--precision``): a doc spells each flag out, so a flag renamed to a longer name fails.
``test_wrong_commands_are_refused`` shows each kind of check refusing a wrong command.

A command with no check here fails (add one, or mark its block), unless the block is marked
illustrative: an HTML comment on the nearest non-blank line before its fence,

    <!-- illustrative: needs a Dask scheduler and workers on other machines -->

with the reason after the colon (required). Its commands are reported as skipped, with the reason.
An untagged fence whose lines start with a command fails too (tag it ``bash`` or ``console`` to
have it checked, ``text`` for a listing), and so does a marker that stands before no shell block.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import importlib.util
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
DOCUMENTS = ["README.md", *sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md")),
             "weights/README.md"]
SHELL_LANGUAGES = {"bash", "sh", "shell", "console"}
FENCE = re.compile(r"^(?P<indent>\s*)```\s*(?P<lang>[\w+-]*)")
MARKER = re.compile(r"^\s*<!--\s*illustrative:(?P<reason>.*?)-->\s*$")
PLUMBING = {".", "source", "cd", "cp", "mkdir", "sleep", "export", "git", "grep"}
#: the first word of a line that makes an untagged fence a shell block in disguise
COMMAND_WORDS = {"ucfnet", "dvc", "python", "python3", "pytest", "bash", "prefect", "dask", "pip", "torchrun"}
REDIRECTIONS = {">", ">>", "<", "2>", "&>", ">&"}
OPERATORS = {"&&", "||", ";", "|", "&"}
PATH_SUFFIXES = {".pt", ".ckpt", ".png", ".jpg", ".pfm", ".json", ".yaml", ".yml", ".onnx", ".parquet", ".py"}


@dataclass(frozen=True)
class Command:
    document: str
    line: int
    argv: tuple[str, ...]
    text: str
    illustrative: str | None  # the marker's reason, or None
    params_file: str  # the params in effect: params.yaml, or the profile copied over it
    index: int = 1  # the command's place on its line
    written: tuple[str, ...] = ()  # the paths earlier commands of its block write

    @property
    def test_id(self) -> str:
        return self.where if self.index == 1 else f"{self.where}#{self.index}"

    @property
    def where(self) -> str:
        return f"{self.document}:{self.line}"


@dataclass
class Fence:
    document: str
    line: int  # the opening fence's line
    language: str
    lines: list[tuple[int, str]] = field(default_factory=list)
    marker: str | None = None  # the illustrative reason, "" when the marker has none
    marker_line: int | None = None


def read_fences(document: str, markdown: str) -> list[Fence]:
    """The fenced blocks of a markdown text, each with the illustrative marker before it (if any)."""
    fences: list[Fence] = []
    current: Fence | None = None
    previous: tuple[int, str] | None = None  # the last non-blank line outside a fence
    for number, text in enumerate(markdown.splitlines(), start=1):
        match = FENCE.match(text)
        if current is not None:
            if match and not match["lang"]:
                fences.append(current)
                current, previous = None, (number, text)
            else:
                current.lines.append((number, text))
            continue
        if match:
            current = Fence(document, number, match["lang"].lower())
            if previous is not None and (marker := MARKER.match(previous[1])):
                current.marker, current.marker_line = marker["reason"].strip(), previous[0]
            continue
        if text.strip():
            previous = (number, text)
    if current is not None:
        raise AssertionError(f"{document}:{current.line}: a fence that is never closed")
    return fences


def logical_lines(fence: Fence) -> list[tuple[int, str]]:
    """(line number, command text) of a shell block: continuations joined, console output left out."""
    out: list[tuple[int, str]] = []
    pending: tuple[int, str] | None = None
    for number, text in fence.lines:
        if pending is None:
            if fence.language == "console":
                if not text.lstrip().startswith("$ "):
                    continue
                text = text.lstrip()[2:]
            pending = (number, "")
        joined = pending[1] + text
        if joined.rstrip().endswith("\\"):
            pending = (pending[0], joined.rstrip()[:-1] + " ")
            continue
        if joined.strip():
            out.append((pending[0], joined))
        pending = None
    if pending is not None and pending[1].strip():
        out.append(pending)
    return out


def split_commands(text: str) -> list[list[str]]:
    """The simple commands of one shell line, comments and redirections dropped."""
    lexer = shlex.shlex(text, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    lexer.commenters = "#"
    commands: list[list[str]] = [[]]
    tokens = list(lexer)
    skip_next = False
    for token in tokens:
        if skip_next:
            skip_next = False
        elif token in OPERATORS:
            commands.append([])
        elif token in REDIRECTIONS:
            skip_next = True
        else:
            commands[-1].append(token)
    return [command for command in commands if command]


ASSIGNMENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*=")
#: a synopsis's optional part: ``[--area]``, ``[--check LEFT RIGHT]``
OPTIONAL_PART = re.compile(r"(?<!\S)\[(-[^\[\]]*)\](?!\S)")


def strip_prefixes(argv: list[str]) -> list[str]:
    """``NAME=value`` assignments and ``nice [-n N]`` before the command itself."""
    argv = list(argv)
    while argv:
        if ASSIGNMENT.match(argv[0]):
            argv.pop(0)
        elif argv[0] == "nice":
            argv.pop(0)
            if argv and argv[0] == "-n":
                del argv[:2]
            elif argv and re.fullmatch(r"-\d+", argv[0]):
                argv.pop(0)
        else:
            break
    return argv


def expand(token: str, variables: dict[str, str]) -> str:
    return re.sub(r"\$\{?([A-Za-z_][A-Za-z0-9_]*)\}?", lambda m: variables.get(m[1], m[0]), token)


#: the flags whose value a command writes
OUTPUT_FLAGS = {"--out", "--out-dir", "--json", "-o", "--output"}


def written_paths(argv: list[str]) -> list[str]:
    """The paths one command writes: its output flags' values, ``cp``'s target, ``mkdir``'s folders."""
    if argv[:1] == ["mkdir"]:
        return [arg for arg in argv[1:] if not arg.startswith("-")]
    if argv[:1] == ["cp"]:
        return argv[-1:]
    out = []
    for number, arg in enumerate(argv):
        flag, equals, value = arg.partition("=")
        if flag in OUTPUT_FLAGS:
            out += [value] if equals else argv[number + 1:number + 2]
    return out


def collect_document(document: str, markdown: str) -> tuple[list[Command], list[str]]:
    """Every command of one document, and the problems with its fences and markers themselves."""
    commands: list[Command] = []
    problems: list[str] = []
    for fence in read_fences(document, markdown):
        if fence.language not in SHELL_LANGUAGES:
            if fence.marker is not None:
                problems.append(f"{document}:{fence.marker_line}: an illustrative marker before a"
                                f" {fence.language or 'untagged'} block (only shell blocks are checked)")
            if not fence.language:
                for number, text in fence.lines:
                    words = text.split()
                    if words and strip_prefixes(words) and strip_prefixes(words)[0] in COMMAND_WORDS:
                        problems.append(f"{document}:{number}: a command in an untagged block: tag it bash or"
                                        f" console to have it checked, text if it is a listing ({text.strip()})")
                        break
            continue
        if fence.marker == "":
            problems.append(f"{document}:{fence.marker_line}: an illustrative marker without its reason")
        variables = {"PWD": str(ROOT)}
        params_file = "params.yaml"
        written: list[str] = []
        for number, text in logical_lines(fence):
            try:
                simple = split_commands(OPTIONAL_PART.sub(r"\1", text))
            except ValueError as error:
                problems.append(f"{document}:{number}: not a shell line ({error}): {text.strip()}")
                continue
            index = 0
            for raw in simple:
                if all(ASSIGNMENT.match(word) for word in raw) or raw[0] == "export":
                    for word in raw:
                        if ASSIGNMENT.match(word):
                            name, _, value = word.partition("=")
                            variables[name] = expand(value, variables)
                    continue
                argv = [expand(word, variables) for word in strip_prefixes(raw)]
                if argv[:1] == ["cp"] and len(argv) == 3 and argv[2] == "params.yaml":
                    params_file = argv[1]
                index += 1
                commands.append(Command(document, number, tuple(argv), text.strip(), fence.marker, params_file,
                                        index, tuple(written)))
                written += written_paths(argv)
    return commands, problems


def collect() -> tuple[list[Command], list[str]]:
    """Every command of every document, and the problems with fences and markers themselves."""
    commands: list[Command] = []
    problems: list[str] = []
    for document in DOCUMENTS:
        found, wrong = collect_document(document, (ROOT / document).read_text(encoding="utf-8"))
        commands += found
        problems += wrong
    return commands, problems


COMMANDS, PROBLEMS = collect()


# ---------------------------------------------------------------------------------------------------
# the checks, one a program


#: run in a subprocess: a module or script with ``ArgumentParser.parse_args`` (and a top-level
#: ``parse_known_args``) stopping the program right after its arguments parsed; exit 0 = parsed
PARSE_ONLY = r"""
import argparse, os, runpy, sys

class Parsed(BaseException):
    pass

original_args, original_known = argparse.ArgumentParser.parse_args, argparse.ArgumentParser.parse_known_args
depth = 0

def parse_args(self, args=None, namespace=None):
    global depth
    self.allow_abbrev = False
    depth += 1
    try:
        original_args(self, args, namespace)
    finally:
        depth -= 1
    raise Parsed

def parse_known_args(self, args=None, namespace=None):
    global depth
    self.allow_abbrev = False
    if depth:  # inside parse_args, or a sub-parser's
        return original_known(self, args, namespace)
    depth += 1
    try:
        original_known(self, args, namespace)
    finally:
        depth -= 1
    raise Parsed

argparse.ArgumentParser.parse_args = parse_args
argparse.ArgumentParser.parse_known_args = parse_known_args
kind, target, *rest = sys.argv[1:]
sys.argv = [target, *rest]
try:
    if kind == "module":
        runpy.run_module(target, run_name="__main__", alter_sys=True)
    else:
        sys.path.insert(0, os.path.dirname(target))
        runpy.run_path(target, run_name="__main__")
except Parsed:
    sys.exit(0)
sys.exit(f"{target} returned without parsing its arguments with argparse")
"""


def fail(message: str) -> NoReturn:
    """The test fails with ``message`` alone: no traceback, no exception it was raised while handling."""
    raise pytest.fail.Exception(message, pytrace=False) from None


def argparse_exit(where: str, program: str, call: Any) -> None:
    """Run ``call`` (which parses); a SystemExit other than 0 is the doc's command refused."""
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr):
            call()
    except SystemExit as exit_:
        if exit_.code not in (0, None):
            fail(f"{where}: `{program}` refuses the doc's arguments (exit {exit_.code}):\n{stderr.getvalue().strip()}")


def no_abbreviations(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The parser and its sub-parsers with abbreviated flags refused (``--chec`` for ``--check``)."""
    parser.allow_abbrev = False
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                no_abbreviations(sub)
    return parser


def check_ucfnet(command: Command) -> None:
    from ucfnet.cli import build_parser
    from ucfnet.errors import DatasetError
    from ucfnet.spec_options import split_options

    args = None

    def parse() -> None:
        nonlocal args
        args = no_abbreviations(build_parser()).parse_args(list(command.argv[1:]))
        if hasattr(args, "check_inputs"):
            args.check_inputs(args)

    argparse_exit(command.where, "ucfnet", parse)
    assert args is not None
    specs = getattr(args, "dataset", None)
    for spec in [specs] if isinstance(specs, str) else specs or []:  # ``teach`` takes --dataset repeated
        try:
            split_options(spec)
        except DatasetError as error:
            fail(f"{command.where}: --dataset {spec}: {error}")
        check_spec_name(command.where, spec, "--dataset")
    checkpoint = getattr(args, "checkpoint", None)
    if checkpoint is not None and Path(checkpoint).parts[:1] == ("weights",):
        assert (ROOT / checkpoint).is_file(), f"{command.where}: --checkpoint {checkpoint} is not in the repository"


def stage_names() -> set[str]:
    dvc_yaml = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))
    params = yaml.safe_load((ROOT / "params.yaml").read_text(encoding="utf-8"))
    names: set[str] = set()
    for name, stage in dvc_yaml["stages"].items():
        names.add(name)
        if "foreach" in stage:
            items = stage["foreach"]
            if isinstance(items, str):  # ${rounds}: a params key
                items = params[items.strip("${} ")]
            names.update(f"{name}@{key}" for key in items)
    return names


def check_stage_targets(command: Command, targets: list[str]) -> None:
    known = stage_names()
    for target in targets:
        if ":" in target or "/" in target:  # dvc.yaml:stage or a path
            assert (ROOT / target.partition(":")[0]).exists(), f"{command.where}: no such target {target}"
        else:
            assert target in known, f"{command.where}: `{target}` is not a stage of dvc.yaml ({sorted(known)})"


def check_params(command: Command, overrides: list[str], tmp_path: Path) -> None:
    """The params in effect validate, after DVC's -S overrides (every sweep combination)."""
    from dvc.exceptions import InvalidArgumentError
    from dvc.utils.cli_parse import to_path_overrides
    from dvc.utils.hydra import apply_overrides, get_hydra_sweeps

    from ucfnet.config import load_params
    from ucfnet.errors import ConfigError

    in_effect = {"params.yaml": command.params_file}
    source = ROOT / command.params_file
    assert source.is_file(), f"{command.where}: {command.params_file} does not exist"
    path_overrides = to_path_overrides(overrides)
    try:
        combinations = get_hydra_sweeps(path_overrides) if path_overrides else [{"params.yaml": []}]
    except Exception as error:  # hydra's parse errors
        fail(f"{command.where}: -S {overrides}: {error}")
    for number, combination in enumerate(combinations):
        for path, path_list in combination.items():
            original = ROOT / in_effect.get(path, path)
            assert original.is_file(), f"{command.where}: -S names {path}, which does not exist"
            copy = tmp_path / f"{number}-{Path(path).name}"
            shutil.copyfile(original, copy)
            try:
                apply_overrides(copy, list(path_list))
            except InvalidArgumentError as error:
                cause = error.__cause__
                fail(f"{command.where}: DVC refuses -S {' '.join(path_list)} on {in_effect.get(path, path)}:"
                            f" {cause or error}")
            try:
                params = load_params(copy)
            except ConfigError as error:
                text = str(error).replace(str(copy), in_effect.get(path, path))
                fail(f"{command.where}: {text}\n  (the doc's command: {command.text})")
            for key, spec in params_specs(params):
                check_spec_name(command.where, spec, key)


def check_dvc(command: Command, tmp_path: Path) -> None:
    import logging

    from dvc.cli import DvcParserError, parse_args

    messages = io.StringIO()
    handler = logging.StreamHandler(messages)
    logger = logging.getLogger("dvc")
    logger.addHandler(handler)
    try:
        with contextlib.redirect_stderr(messages):
            args = parse_args(list(command.argv[1:]))
    except (DvcParserError, SystemExit):
        fail(f"{command.where}: DVC's parser refuses `{command.text}`:\n{messages.getvalue().strip()}")
    finally:
        logger.removeHandler(handler)
    verb = list(command.argv[1:3])
    if verb[:1] == ["repro"] or verb == ["exp", "run"]:
        check_stage_targets(command, list(getattr(args, "targets", None) or []))
        check_params(command, list(getattr(args, "set_param", None) or []), tmp_path)


def scratch_project(tmp_path: Path, argv: list[str]) -> Path:
    """A folder to parse a script's arguments in: copies of the project files, links to the named paths
    that exist, empty stand-ins for those an earlier step writes."""
    scratch = tmp_path / "project"
    scratch.mkdir()
    for name in ("dvc.yaml", "params.yaml", "prefect.yaml"):
        shutil.copyfile(ROOT / name, scratch / name)
    for token in argv:
        if token.startswith("-") or ":" in token or "://" in token or token in (".", ".."):
            continue
        path = Path(token)
        if path.is_absolute() or ".." in path.parts or re.fullmatch(r"[\d.]+", token):
            continue
        if not (token.endswith("/") or path.suffix in PATH_SUFFIXES or "/" in token):
            continue
        target = scratch / path
        if target.exists() or target.is_symlink():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        if (ROOT / path).exists():
            target.symlink_to(ROOT / path)
        elif path.suffix in PATH_SUFFIXES:
            target.touch()
        else:
            target.mkdir(parents=True)
    return scratch


def check_pytest_args(command: Command, args: list[str]) -> None:
    paths = [arg for arg in args if not arg.startswith("-") and arg.startswith("tests")]
    for arg in paths:
        assert (ROOT / arg.partition("::")[0]).exists(), f"{command.where}: no test path {arg}"


def check_python(command: Command, tmp_path: Path) -> None:
    argv = list(command.argv[1:])
    if argv[:2] == ["-m", "pytest"]:
        check_pytest_args(command, argv[2:])
        return
    if argv[:1] == ["-m"]:
        module, rest = argv[1], argv[2:]
        assert importlib.util.find_spec(module) is not None, f"{command.where}: no module {module}"
        kind, target = "module", module
    else:
        script, rest = argv[0], argv[1:]
        assert (ROOT / script).is_file(), f"{command.where}: no script {script}"
        kind, target = "script", str(ROOT / script)
    environment = {**os.environ, "OMP_NUM_THREADS": "1",
                   "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    result = subprocess.run([sys.executable, "-c", PARSE_ONLY, kind, target, *rest],
                            cwd=scratch_project(tmp_path, rest), env=environment, capture_output=True, text=True,
                            timeout=300)
    if result.returncode:
        fail(f"{command.where}: `{command.text}` refused its arguments (exit {result.returncode}):\n"
                    f"{result.stderr.strip()}")


def ucfnet_env_verbs(script: Path) -> set[str]:
    """The verbs the script's ``case`` handles."""
    text = script.read_text(encoding="utf-8")
    body = text[text.index("case "):text.index("esac")]
    verbs: set[str] = set()
    for pattern in re.findall(r"^\s*([\w|-]+)\)", body, flags=re.M):
        verbs.update(pattern.split("|"))
    return verbs


def check_bash(command: Command, tmp_path: Path) -> None:
    script, *rest = command.argv[1:]
    assert (ROOT / script).is_file(), f"{command.where}: no script {script}"
    if script == "scripts/campaign_gpu_burst.sh":
        flags = set(re.findall(r'"\$\{1:-\}" = "(--[\w-]+)"', (ROOT / script).read_text(encoding="utf-8")))
        assert len(rest) <= 1 and set(rest) <= flags, \
            f"{command.where}: {script} takes one of {sorted(flags)}, not {rest}"
        return
    if script != "scripts/ucfnet-env.sh":
        fail(f"{command.where}: no check for `bash {script}` (add one here, or mark the block illustrative)")
    verbs = ucfnet_env_verbs(ROOT / script)
    assert rest and rest[0] in verbs, f"{command.where}: {script} handles {sorted(verbs)}, not {rest[:1]}"
    if rest[0] == "repro":
        check_dvc(Command(command.document, command.line, ("dvc", "repro", *rest[1:]), command.text,
                          command.illustrative, command.params_file), tmp_path)
    elif rest[0] == "test":
        check_pytest_args(command, rest[1:])


def check_prefect(command: Command) -> None:
    from cyclopts import CycloptsError
    from prefect.cli._app import _app

    try:
        _app.parse_args(list(command.argv[1:]), print_error=False, exit_on_error=False, help_on_error=False)
    except CycloptsError as error:
        fail(f"{command.where}: the prefect CLI refuses `{command.text}`: {error}")


def check_dask(command: Command) -> None:
    """The dask CLI (click; distributed adds ``scheduler`` and ``worker`` as entry points)."""
    from importlib.metadata import entry_points

    from dask import cli

    for point in entry_points(group="dask_cli"):
        if point.name not in cli.cli.commands:
            cli._register_command_ep(cli.cli, point)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # click 8.2's protected_args
        _resolve_click(command, cli.cli, list(command.argv[1:]))


def _resolve_click(command: Command, group: Any, args: list[str]) -> None:
    """Parse ``args`` down the click groups to the leaf command, invoking nothing."""
    import click

    try:
        context = group.make_context("dask", list(args), resilient_parsing=False)
        while isinstance(group, click.Group) and context.protected_args + context.args:
            _, group, args = group.resolve_command(context, context.protected_args + context.args)
            context = group.make_context(group.name, list(args), parent=context)
    except click.ClickException as error:
        fail(f"{command.where}: the dask CLI refuses `{command.text}`: {error.format_message()}")


def check_pip(command: Command) -> None:
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    section = text.split("[project.optional-dependencies]", 1)[1].split("\n[", 1)[0]
    extras = set(re.findall(r"^([\w-]+)\s*=", section, flags=re.M))
    for arg in command.argv[2:]:
        if match := re.fullmatch(r"\.\[([\w,-]+)\]", arg):
            for extra in match[1].split(","):
                assert extra in extras, f"{command.where}: pyproject.toml has no extra [{extra}] ({sorted(extras)})"


def check_torchrun(command: Command) -> None:
    from torch.distributed.run import get_args_parser

    args = None

    def parse() -> None:
        nonlocal args
        args = get_args_parser().parse_args(list(command.argv[1:]))

    argparse_exit(command.where, "torchrun", parse)
    assert args is not None
    if args.module:
        assert importlib.util.find_spec(args.training_script) is not None, \
            f"{command.where}: no module {args.training_script}"
    else:
        assert (ROOT / args.training_script).is_file(), f"{command.where}: no script {args.training_script}"


def check_spec_name(where: str, spec: str, what: str) -> None:
    """A dataset spec names a layout (``pairs:DIR``) or a built-in dataset."""
    from ucfnet.data.specs import parse_spec
    from ucfnet.errors import DatasetError
    from ucfnet.spec_options import split_options

    try:
        parse_spec(split_options(spec)[0])
    except DatasetError as error:
        fail(f"{where}: {what} {spec}: {error}")


def params_specs(params: Any) -> list[tuple[str, str]]:
    """(key, spec) of every dataset spec of a validated params object."""
    specs = [(f"targets[{n}]", spec) for n, spec in enumerate(params.targets)]
    specs += [(f"evaluate.targets[{n}]", spec) for n, spec in enumerate(params.evaluate.targets)]
    specs += [("pretrain.dataset", params.pretrain.dataset), ("area_net.dataset", params.area_net.dataset)]
    mono = getattr(params.mono, "dataset", None)
    return specs + ([("mono.dataset", mono)] if mono else [])


@functools.cache
def repository_paths() -> frozenset[str]:
    """Every file of the repository (tracked, or new and not ignored) and every folder above one."""
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, text=True, check=True).stdout.split("\n")
    paths = set()
    for name in filter(None, listed):
        parts = Path(name).parts
        paths.update("/".join(parts[:end]) for end in range(1, len(parts) + 1))
    return frozenset(paths)


@functools.cache
def stage_outputs() -> tuple[str, ...]:
    """The outs, metrics and plots of every stage of dvc.yaml (foreach resolved, as DVC resolves it)."""
    from dvc.repo import Repo

    with Repo(str(ROOT)) as repo:
        return tuple(sorted({str(out.def_path) for stage in repo.index.stages for out in stage.outs}))


def named_paths(argv: tuple[str, ...]) -> list[str]:
    """The relative paths a command names: tokens with a ``/`` or a file suffix, a spec's folder."""
    from ucfnet.data.specs import KNOWN_KINDS

    paths = []
    for token in argv[1:]:
        value = token.partition("=")[2] if token.startswith("-") else token
        kind, colon, rest = value.partition(":")
        if colon and kind in KNOWN_KINDS:
            value = rest
        value = value.partition("?")[0]
        if (not value or value.startswith(("-", "/", "~")) or "://" in value or ":" in value
                or re.search(r"[$*{}<>\[\]]", value)):
            continue
        if "/" in value or Path(value).suffix in PATH_SUFFIXES:
            paths.append(value)
    return paths


def check_named_files(command: Command) -> None:
    """Each repository path a command names exists, or a stage or an earlier command writes it."""
    outputs = stage_outputs()
    top = {path for path in repository_paths() if "/" not in path} | {Path(out).parts[0] for out in outputs}
    written = {path.rstrip("/") for path in (*command.written, *written_paths(list(command.argv)))}
    data_outputs = {Path(out).parts[1] for out in outputs if Path(out).parts[0] == "data" and len(Path(out).parts) > 1}
    for raw in named_paths(command.argv):
        path = Path(raw).as_posix().removeprefix("./").rstrip("/")
        parts = Path(path).parts
        if not parts or parts[0] not in top or path in repository_paths():
            continue  # the reader's own path, or one in the repository
        if any(path == out or path.startswith(out + "/") for out in (*outputs, *written)):
            continue
        if parts[0] == "data" and (len(parts) < 2 or parts[1] not in data_outputs):
            continue  # the reader's data (data/inbox, data/cfnet): no stage writes there
        fail(f"{command.where}: `{raw}` is not in the repository, not written by a stage of dvc.yaml, nor by an"
             f" earlier command of its block ({command.text})")


def check_command(command: Command, tmp_path: Path) -> None:
    """The program's own check, then the paths the command names."""
    check_program(command, tmp_path)
    check_named_files(command)


def check_program(command: Command, tmp_path: Path) -> None:
    program = command.argv[0]
    if program in PLUMBING:
        if program == "cp" and command.argv[-1] == "params.yaml":
            assert (ROOT / command.argv[1]).is_file(), f"{command.where}: no profile {command.argv[1]}"
        return
    if program == "ucfnet":
        check_ucfnet(command)
    elif program == "dvc":
        check_dvc(command, tmp_path)
    elif program in ("python", "python3"):
        check_python(command, tmp_path)
    elif program == "pytest":
        check_pytest_args(command, list(command.argv[1:]))
    elif program == "bash":
        check_bash(command, tmp_path)
    elif program == "prefect":
        check_prefect(command)
    elif program == "dask":
        check_dask(command)
    elif program == "pip":
        check_pip(command)
    elif program == "torchrun":
        check_torchrun(command)
    else:
        fail(f"{command.where}: no check for `{program}` ({command.text}): add one to {Path(__file__).name},"
                    " or mark the block illustrative with the reason")


# ---------------------------------------------------------------------------------------------------
# the tests


def test_every_document_is_read() -> None:
    documents = {command.document for command in COMMANDS}
    assert {"README.md", "docs/own-camera.md", "weights/README.md"} <= documents, documents


def test_fences_and_markers() -> None:
    assert not PROBLEMS, "\n".join(PROBLEMS)


@pytest.mark.parametrize("command", COMMANDS, ids=[command.test_id for command in COMMANDS])
def test_doc_command(command: Command, tmp_path: Path) -> None:
    if command.illustrative is not None:
        pytest.skip(f"illustrative: {command.illustrative}")
    check_command(command, tmp_path)


#: wrong commands, one a kind of check: each must be refused (the checks above do bite)
WRONG = [
    ("ucfnet infer --checkpoint m.pt --precison bf16 left.png right.png --out out/", "unrecognized arguments"),
    ("ucfnet infer --checkpoint m.pt --prec bf16 left.png right.png --out out/", "unrecognized arguments"),
    ("ucfnet infer --checkpoint m.pt left.png --out out/", "RIGHT is missing"),
    ("ucfnet infer --checkpoint m.pt --dataset 'pairs:cam?scale=2' --out out/", "scale"),
    ("ucfnet infer --checkpoint weights/missing.pt left.png right.png --out out/", "not in the repository"),
    ("dvc exp run -S rounds.r2.threshold=2.0", "an area threshold must lie in (0, 1)"),
    ("dvc exp run -S pretrain.no_such_key=1", "DVC refuses"),
    ("dvc exp run -S rounds.r2.epochs=1.5", "rounds.r2.epochs"),
    ("dvc exp run --quue", "unrecognized arguments: --quue"),
    ("dvc repro no_such_stage", "not a stage of dvc.yaml"),
    ("python -m flows.pipeline --root . --targett evaluate", "unrecognized arguments: --targett"),
    ("python benchmarks/forward.py --run 5", "unrecognized arguments: --run"),
    ("python -m flows.no_such_flow", "no module"),
    ("bash scripts/ucfnet-env.sh reproduce", "handles"),
    ("bash scripts/campaign_gpu_burst.sh --wheel", "takes one of"),
    ("bash scripts/ucfnet-env.sh test tests/no_such_test.py", "no test path"),
    ("prefect flow-run ls --flow-nam ucfnet-pipeline", "Unknown option"),
    ("dask worker tcp://HOST:8786 --nthread 1", "No such option"),
    ('pip install -e ".[gpu]"', "no extra [gpu]"),
    ("torchrun --nproc_per_node 2 -m stages.no_such_stage", "no module"),
    ("make all", "no check for `make`"),
    ("ucfnet evaluate --checkpoint m.pt --dataset middlebury-motorcyle", "middlebury-motorcyle"),
    ("dvc exp run -S targets=[middlebury-motorcyle]", "targets[0] middlebury-motorcyle"),
    ("ucfnet infer --checkpoint runs/no_such_stage/model.pt left.png right.png --out out/", "not written by a stage"),
    ("cp weights/missing.pt here.pt", "not in the repository"),
]


@pytest.mark.parametrize(("text", "expected"), WRONG, ids=[text for text, _ in WRONG])
def test_wrong_commands_are_refused(text: str, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) \
        -> None:
    (argv,) = split_commands(text)
    command = Command("self-test.md", 1, tuple(argv), text, None, "params.yaml")
    with pytest.raises((pytest.fail.Exception, AssertionError)) as refused:
        check_command(command, tmp_path)
    message = str(refused.value) + capsys.readouterr().err
    assert expected in message, message


SAMPLE = """\
<!-- illustrative: needs a GPU -->

```bash
make all
```

```console
$ ucfnet results --check \\
    --root .
README.md: up to date
```

<!-- illustrative: -->
```sh
W=weights/w.pt
cp params/paper.yaml params.yaml; OMP_NUM_THREADS=1 nice -n 5 ucfnet infer --checkpoint $W a b --out o  # c
```

<!-- illustrative: a listing -->
```
ucfnet/   the package
python benchmarks/forward.py
```
"""


def test_markers_and_lines_are_read() -> None:
    commands, problems = collect_document("sample.md", SAMPLE)
    assert [(c.line, c.argv[0], c.illustrative) for c in commands] == [
        (4, "make", "needs a GPU"), (8, "ucfnet", None), (16, "cp", ""), (16, "ucfnet", "")]
    assert commands[1].argv == ("ucfnet", "results", "--check", "--root", ".")
    assert commands[3].argv[3] == "weights/w.pt" and commands[3].params_file == "params/paper.yaml"
    assert commands[3].test_id == "sample.md:16#2"
    assert problems == [
        "sample.md:13: an illustrative marker without its reason",
        "sample.md:19: an illustrative marker before a untagged block (only shell blocks are checked)",
        "sample.md:22: a command in an untagged block: tag it bash or console to have it checked, text if it is a"
        " listing (python benchmarks/forward.py)",
    ]


def test_a_path_an_earlier_command_of_the_block_writes_may_be_named() -> None:
    block = ("```bash\nucfnet import-cfnet data/cfnet/sceneflow.ckpt --out runs/cfnet.pt\n"
             "ucfnet infer --checkpoint runs/cfnet.pt left.png right.png --out maps/\n```\n")
    commands, _ = collect_document("sample.md", block)
    assert commands[1].written == ("runs/cfnet.pt",)
    check_named_files(commands[1])
    with pytest.raises(pytest.fail.Exception, match=r"runs/cfnet\.pt"):
        check_named_files(dataclasses.replace(commands[1], written=()))
