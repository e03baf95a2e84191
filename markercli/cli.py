"""The `markercli` command line. Thin: parse options, call a library function, print.

Library code raises :class:`markercli.errors.MarkercliError`; :func:`main` turns
it into one line per problem on stderr and the error's exit code (2 for bad
input, 1 for failures at run time).

Each subcommand has its own section below. Options that are lengths carry
their unit in the name (``--size-mm``, ``--alt-m``); angles are degrees.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from markercli import __version__
from markercli.config import Project, load_project
from markercli.errors import ConfigError, InputError, MarkercliError

app = typer.Typer(
    name="markercli",
    help="Find a printed fiducial marker with a drone's camera and fly to it.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

#: stdout for results, stderr for progress, notes and errors
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def project_of(ctx: typer.Context) -> Project:
    """The project (markercli.yaml and default file names) for this invocation."""
    root = ctx.find_root()
    if root.obj is None:
        root.obj = load_project(None)
    return root.obj


def _command_params(group, path: list[str]) -> set[str] | None:
    cmd = group
    for name in path:
        if name not in getattr(cmd, "commands", {}):
            return None
        cmd = cmd.commands[name]
    return {p.name for p in cmd.params if p.name}


def _default_map(group, project: Project) -> dict:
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
            pname = key.replace("-", "_").lstrip("_")
            if pname not in params:
                problems.append(f"{src}: defaults.{cmd_path}.{key}: '{cmd_path}' has no option --{key.replace('_', '-')}")
            else:
                node[pname] = value
    if problems:
        raise ConfigError(problems)
    return dmap


def _version(value: bool) -> None:
    if value:
        out.print(f"markercli {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    config: Annotated[
        Optional[Path],
        typer.Option("--config", help="Project file naming the camera/markers/target/vehicle/mission/world files "
                     "and per-command defaults. Default: ./markercli.yaml if present.", dir_okay=False),
    ] = None,
    version: Annotated[
        bool, typer.Option("--version", help="Print the version and exit.", callback=_version, is_eager=True)
    ] = False,
) -> None:
    """Find a printed fiducial marker with a drone's camera and fly to it.

    Config files are looked up as flag > markercli.yaml entry > ./camera.yaml,
    ./markers.yaml, ./target.yaml, ./vehicle.yaml, ./mission.yaml, ./world.yaml.
    """
    project = load_project(config)
    ctx.obj = project
    ctx.default_map = _default_map(ctx.command, project)


# ---------------------------------------------------------------------------
# init
# ---------------------------------------------------------------------------


@app.command()
def init(
    folder: Annotated[Path, typer.Argument(help="Folder to write the starter files into.", file_okay=False)] = Path("."),
    force: Annotated[bool, typer.Option("--force", help="Overwrite files that already exist.")] = False,
) -> None:
    """Write a commented starter markercli.yaml and example config files."""
    from markercli.project_init import write_starter_files

    written, skipped = write_starter_files(folder, force=force)
    for p in written:
        out.print(f"wrote {p}")
    for p in skipped:
        err.print(f"kept existing {p} (use --force to overwrite)")


# ---------------------------------------------------------------------------
# gen  (issue: foundation)
# ---------------------------------------------------------------------------
# <<gen>>


# ---------------------------------------------------------------------------
# calibrate  (issue: calibrate)
# ---------------------------------------------------------------------------
# <<calibrate>>


# ---------------------------------------------------------------------------
# detect, geolocate  (issue: detect/geolocate)
# ---------------------------------------------------------------------------
# <<detect>>


# ---------------------------------------------------------------------------
# sim  (issue: sim)
# ---------------------------------------------------------------------------
# <<sim>>


# ---------------------------------------------------------------------------
# fly  (issue: fly)
# ---------------------------------------------------------------------------
# <<fly>>


# ---------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (also used by tests in-process)."""
    command = typer.main.get_command(app)
    try:
        command.main(args=argv if argv is not None else sys.argv[1:], prog_name="markercli", standalone_mode=True)
    except MarkercliError as exc:
        for line in exc.lines:
            err.print(f"error: {line}", markup=False)
        return exc.exit_code
    except SystemExit as exc:  # click's standalone mode ends every run with sys.exit
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except KeyboardInterrupt:
        err.print("interrupted")
        return 130
    except OSError as exc:
        where = f": {exc.filename}" if exc.filename else ""
        err.print(f"error: {exc.strerror or exc}{where}", markup=False)
        return 1
    return 0


def run() -> None:  # pragma: no cover - console script wrapper
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    run()
