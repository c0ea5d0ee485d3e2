"""`stereovo` console script: the Rust CLI, run through the extension module."""

import sys

from ._stereovo_rs import _cli_main


def main() -> None:
    sys.exit(_cli_main(["stereovo", *sys.argv[1:]]))
