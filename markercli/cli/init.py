"""`markercli init`: a commented starter project in a folder."""

from pathlib import Path
from typing import Annotated

import typer

from markercli.cli.app import app, err, out
from markercli.cli.options import PlainCommand



@app.command(cls=PlainCommand)
def init(
    folder: Annotated[Path, typer.Argument(help="Folder to write the starter files into.", metavar="DIR")] = Path("."),
    force: Annotated[bool, typer.Option("--force", help="Overwrite files that already exist.")] = False,
) -> None:
    """Write a commented starter markercli.yaml and example config files."""
    from markercli.project_init import write_starter_files

    written, skipped = write_starter_files(folder, force=force)
    for p in written:
        out.print(f"wrote {p}")
    for p in skipped:
        err.print(f"kept existing {p} (use --force to overwrite)")


