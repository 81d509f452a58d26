"""What every command shares on the command line: one-line refusals of a bad flag, and help without markup."""

from __future__ import annotations

import argparse
import re
import sys
from typing import NoReturn


class CommandParser(argparse.ArgumentParser):
    """The commands' argument parser: a bad flag or value is one line on stderr, ``PROG: error: MESSAGE (see
    --help)``, and exit code 2, as every other usage error of the front doors (argparse alone prints the whole
    usage block first)."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def help_text(doc: str) -> str:
    """A module docstring as ``--help`` prints it: reStructuredText roles and literals as plain text.

    Examples:
        >>> help_text("Rows go to ``RUN_DIR/x.json`` (:mod:`memory.cache`); **t-DGR** first.")
        'Rows go to RUN_DIR/x.json (memory.cache); t-DGR first.'
    """
    doc = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", doc)
    return re.sub(r"``([^`]+)``|\*\*([^*]+)\*\*", lambda m: m.group(1) or m.group(2), doc)
