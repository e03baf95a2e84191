"""The `markercli` application: the Typer app, the consoles, the project lookup and the error mapping.

Library code raises :class:`markercli.errors.MarkercliError`; :func:`main` turns
it into one line per problem on stderr and the error's exit code (2 for bad
input, 1 for failures at run time). Each subcommand lives in its own module of
this package and only parses, calls one library function and renders.

Importing this package must stay cheap (``markercli --help`` in a shell loop):
command modules import their libraries inside the command functions. They also
do without ``from __future__ import annotations``: Typer reads every command's
signature at each start, and string annotations cost it an ``eval`` apiece
(~15 ms over all the commands, for every run and every --help).
"""

import contextlib
import errno
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli import __version__
from markercli.errors import ConfigError, InputError, MarkercliError, stopped_by


class _WorkflowOrder(typer.core.TyperGroup):
    """--help lists the commands in the order of the workflow (and the README), not the order of
    registration, which put the `gen` and `calibrate` groups last."""

    ORDER = ("init", "gen", "calibrate", "detect", "geolocate", "sim", "fly", "sweep")

    def list_commands(self, ctx) -> list[str]:
        names = super().list_commands(ctx)
        return sorted(names, key=lambda n: self.ORDER.index(n) if n in self.ORDER else len(self.ORDER))


app = typer.Typer(
    cls=_WorkflowOrder,
    name="markercli",
    help="Find a printed fiducial marker with a drone's camera and fly to it.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,  # plain help: no <bool> placeholders on flags, one column of options
    context_settings={"help_option_names": ["-h", "--help"]},
)


class _LazyConsole:
    """A rich Console made on first use (rich.console costs ~60 ms to import: --help needs none)."""

    def __init__(self, **kwargs):
        self._kwargs = kwargs
        self._console = None

    @property
    def console(self):
        """The rich Console itself (for rich.progress and rich.live, which need the real object)."""
        return self._get()

    def __getattr__(self, name):
        return getattr(self._get(), name)

    def print(self, *objects, markup: bool | None = None, **kwargs) -> None:
        """Console.print; plain text (``markup=False``, strings, no other option) is written as it is,
        without rich: a `gen` or `detect --json` that prints a line need not import it (issue 13).
        (Rich would also turn ``:smile:`` in a file name into an emoji and drop control characters.)"""
        try:
            if markup is False and not kwargs and all(isinstance(o, str) for o in objects):
                stream = sys.stderr if self._kwargs.get("stderr") else sys.stdout
                stream.write(" ".join(objects) + "\n")
                return
            self._get().print(*objects, markup=markup, **kwargs)
        except OSError as exc:
            if self._kwargs.get("stderr") or exc.errno == errno.EPIPE:
                raise  # a closed pipe (`| head`) ends quietly, as click does
            raise stdout_failed(exc) from None

    def _get(self):
        if self._console is None:
            from rich.console import Console

            kw = dict(self._kwargs)
            if kw.pop("stdout_width", False):
                # piped into a file or another program, tables get 200 columns rather than rich's 80,
                # so that latitudes and paths are not cut to "-35.3632…"
                kw["width"] = None if sys.stdout.isatty() or os.environ.get("COLUMNS") else 200
            self._console = Console(**kw)
        return self._console


def _stdout_to_null() -> None:
    """Point stdout at the null device: what is left in its buffer, flushed at exit, fails no more."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)


def stdout_failed(exc: OSError) -> InputError:
    """The one line for a write to the standard output that failed (`> /dev/full`, a full disk)."""
    _stdout_to_null()
    return InputError(f"cannot write the standard output: {exc.strerror or exc}")


def _flush_stdout() -> None:
    """Flush what is still buffered for stdout: InputError naming it if that fails (a closed pipe,
    `| head`, ends quietly)."""
    try:
        sys.stdout.flush()
    except OSError as exc:
        if exc.errno == errno.EPIPE:
            _stdout_to_null()
            return
        raise stdout_failed(exc) from None


#: stdout for results, stderr for progress, notes and errors
out = _LazyConsole(highlight=False, soft_wrap=True, stdout_width=True)
err = _LazyConsole(stderr=True, highlight=False, soft_wrap=True)


@dataclass
class Invocation:
    """What one run of the CLI knows before a command runs: whether --help was asked for, and the project."""

    help_requested: bool = False
    project: object = None  # markercli.config.Project, loaded by the root callback


def project_of(ctx: typer.Context):
    """The project (markercli.yaml and default file names) for this invocation (a markercli.config.Project)."""
    inv = ctx.find_root().obj
    if not isinstance(inv, Invocation):
        inv = ctx.find_root().obj = Invocation()
    if inv.project is None:
        from markercli.config import load_project

        inv.project = load_project(None)
    return inv.project


def _command_params(group, path: list[str]) -> dict[str, str] | None:
    """Option names a command accepts in `defaults` -> click parameter names:
    the long flag as in --help (``json`` for ``--json`` even when the Python
    parameter is ``json_out``) and the parameter name itself."""
    cmd = group
    for name in path:
        if name not in getattr(cmd, "commands", {}):
            return None
        cmd = cmd.commands[name]
    names: dict[str, str] = {}
    params = list(cmd.params)
    default = getattr(cmd, "default_command", None)
    if default in getattr(cmd, "commands", {}):
        # a group that runs a default subcommand (calibrate -> calibrate run) takes its options too
        params += cmd.commands[default].params
    for p in params:
        if not p.name:
            continue
        names[p.name] = p.name
        for opt in getattr(p, "opts", []):
            if opt.startswith("--"):
                names[opt[2:].replace("-", "_")] = p.name
    return names


def _default_map(group, project) -> dict:
    """Project `defaults` as click's default_map, checking every name."""
    problems, dmap = [], {}
    src = project.source or "markercli.yaml"
    for cmd_path, values in project.config.defaults.items():
        path = cmd_path.split()
        params = _command_params(group, path)
        if params is None:
            problems.append(f"{src}: defaults.{cmd_path}: no such command")
            continue
        node = dmap
        for name in path:
            node = node.setdefault(name, {})
        for key, value in (values or {}).items():
            pname = params.get(key.replace("-", "_").lstrip("_"))
            if pname is None:
                problems.append(f"{src}: defaults.{cmd_path}.{key}: '{cmd_path}' has no option --{key.replace('_', '-')}")
            else:
                node[pname] = value
    if problems:
        raise ConfigError(problems)
    return dmap


def _version(value: bool) -> None:
    if value:
        out.print(f"markercli {__version__}", markup=False)
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    config: Annotated[
        Optional[Path],
        typer.Option("--config", metavar="FILE", dir_okay=False,
                     help="Project file naming the camera/markers/target/vehicle/mission/world files "
                     "and per-command defaults. Default: ./markercli.yaml if present."),
    ] = None,
    version: Annotated[
        bool, typer.Option("--version", help="Print the version and exit.", callback=_version, is_eager=True)
    ] = False,
) -> None:
    """Find a printed fiducial marker with a drone's camera and fly to it.

    Config files are looked up as flag > markercli.yaml entry > ./camera.yaml,
    ./markers.yaml, ./target.yaml, ./vehicle.yaml, ./mission.yaml, ./world.yaml.
    """
    inv = ctx.obj if isinstance(ctx.obj, Invocation) else Invocation()
    ctx.obj = inv
    if inv.help_requested and config is None:
        return  # --help needs no project file (and must work when ./markercli.yaml is broken)
    from markercli.config import Project, load_project

    try:
        inv.project = load_project(config)
        ctx.default_map = _default_map(ctx.command, inv.project)
    except ConfigError:
        if not inv.help_requested:
            raise
        inv.project = Project(root=Path.cwd())


def _click_exception_type() -> type:
    """click's ClickException as Typer bundles it, found through Typer's public BadParameter."""
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


def _format_click_error(exc) -> str:
    ctx = getattr(exc, "ctx", None)
    hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
    param = getattr(exc, "param", None)
    if ctx is not None and param is not None and param.name:
        source = ctx.get_parameter_source(param.name)
        if source is not None and source.name == "DEFAULT_MAP":
            inv = ctx.find_root().obj
            src = getattr(getattr(inv, "project", None), "source", None) or "markercli.yaml"
            hint = f" (the value comes from 'defaults:' in {src})"
    return f"error: {exc.format_message().rstrip('.')}{hint}"


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (also used by tests in-process)."""
    code = _main(argv)
    try:
        _flush_stdout()  # after an error too: a failed flush at exit would be a traceback-like note, exit 120
    except InputError as exc:
        if code == 0:
            err.print(f"error: {exc}", markup=False)
            code = exc.exit_code
    return code


def _main(argv: list[str] | None) -> int:
    """The commands are registered on `app` by the package :mod:`markercli.cli`, which Python
    imports before this module."""

    args = list(argv if argv is not None else sys.argv[1:])
    before_dashes = args[:args.index("--")] if "--" in args else args
    inv = Invocation(help_requested=any(a in ("-h", "--help") for a in before_dashes))
    command = typer.main.get_command(app)
    click_exception = _click_exception_type()
    try:
        rv = command.main(args=args, prog_name="markercli", standalone_mode=False, obj=inv)
        return rv if isinstance(rv, int) else 0
    except click_exception as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # the help has been printed already
            return exc.exit_code
        err.print(_format_click_error(exc), markup=False)  # a bad value, a missing option, an unknown command
        return exc.exit_code
    except typer.Abort:
        err.print("aborted", markup=False)
        return 1
    except MarkercliError as exc:
        for line in exc.lines:
            err.print(f"error: {line}", markup=False)
        return exc.exit_code
    except SystemExit as exc:  # click's standalone mode ends every run with sys.exit
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except KeyboardInterrupt as exc:
        err.print(f"interrupted: stopped by {stopped_by(exc)}; nothing half-written was kept", markup=False)
        return 130
    except OSError as exc:
        where = f": {exc.filename}" if exc.filename else ""
        err.print(f"error: {exc.strerror or exc}{where}", markup=False)
        return 1


def run() -> None:  # pragma: no cover - console script wrapper
    sys.exit(main())
