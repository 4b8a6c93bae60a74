"""The error type of bad user input (a missing or malformed file, a flag out of range): every
`pico` subcommand lets it through and pico_ros/cli.py prints it as one line, exit status 2."""
from __future__ import annotations


class InputError(ValueError):
    """Input the user can fix; the message is the whole explanation (no traceback)."""
