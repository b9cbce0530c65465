"""Command line ``rattle bag {info,recover} ...``: dispatches to :mod:`.info` and :mod:`.recover`.

Its own module, so that the package's ``__init__`` (the error classes every submodule imports)
imports none of its submodules.
"""

from __future__ import annotations

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Command line: ``rattle bag {info,recover} ...`` (dispatches to the submodules).

    Parameters
    ----------
    argv : list of str, optional
        ``[SUBCOMMAND, ARGS...]`` (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status of the subcommand; 2 for an unknown one.
    """
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"info": "summary of a bag (exit 2 for missing/corrupt bags)", "recover": "rebuild a torn bag"}
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in commands:
        out = sys.stdout if argv and argv[0] in ("-h", "--help") else sys.stderr
        print("usage: rattle bag {info,recover} BAG [options]", file=out)
        for name, text in commands.items():
            print(f"  {name:<8} {text}", file=out)
        return 0 if out is sys.stdout else 2
    if argv[0] == "info":
        from .info import main as sub
    else:
        from .recover import main as sub
    return sub(argv[1:])
