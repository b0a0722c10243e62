"""The `kust` command: a thin dispatcher.

Sub-commands are registered under the entry-point group ``kust.commands``; each points at a
``register(parser)`` function that adds its arguments and sets ``func`` (called with the parsed
namespace, returning the exit code). Only the chosen sub-command's module is imported.
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib.metadata import entry_points, version

from .errors import InputError

GROUP = "kust.commands"


def _commands():
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def _usage(cmds) -> str:
    lines = ["usage: kust COMMAND [ARGS...]", "", "commands:"]
    for name in sorted(cmds):
        lines.append(f"  {name}")
    lines.append("")
    lines.append("`kust COMMAND --help` describes one command.")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmds = _commands()
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(cmds))
        return 0 if argv else 2
    if argv[0] == "--version":
        print(f"kust {version('kust')}")
        return 0
    name = argv[0]
    if name not in cmds:
        print(f"kust: error: unknown command {name!r} (expected one of: {', '.join(sorted(cmds))})", file=sys.stderr)
        return 2
    register = cmds[name].load()
    parser = argparse.ArgumentParser(prog=f"kust {name}", description=(register.__doc__ or "").strip() or None)
    register(parser)
    args = parser.parse_args(argv[1:])
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except InputError as exc:
        print(f"kust {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into `head` and the like: not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a file that cannot be read or written: name it, no traceback
        print(f"kust {name}: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
