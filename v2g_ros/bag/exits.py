"""Exit codes and error reporting shared by `v2g bag` and the recorder and player executables:
an error a user can act on is one line on stderr and exit status 2, never a traceback."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

EXIT_BAD_INPUT = 2
EXIT_MISMATCH = 1


def run_bag_command(command: str, function: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """function(args) for `v2g bag <command>`, its errors reported as one line."""
    from v2g_ros.bag.reader import BagError
    from v2g_ros.bag.writer import BagExistsError

    try:
        return function(args)
    except (BagError, BagExistsError, ValueError, OSError) as error:
        print(f"v2g bag {command}: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        if getattr(args, "loop", False):  # a looping replay ends by Ctrl-C
            print(f"v2g bag {command}: stopped")
            return 0
        print(f"v2g bag {command}: interrupted", file=sys.stderr)
        return 130
