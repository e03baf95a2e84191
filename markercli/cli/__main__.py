"""`python -m markercli.cli ...` runs the command line."""

from markercli.cli.app import run

run()
