"""How the tools end on a user's mistake: one line ``<tool>: error: <what and what to do>`` on stderr and exit code
2, argparse's own form, instead of a traceback.

    if __name__ == "__main__":
        sys.exit(run_tool(main))

The mistakes a user makes are the errors the project raises for its input: a file that is not there or cannot be
read (``OSError``), a value, recording, topic, config key or weights file it refuses (``ValueError`` and its kinds:
``BagError``, ``TFError``, ``BadFrame``, ``ConfigError``), a missing key (``KeyError``) and a full memory
(``MemoryCapacityError``). Any other exception is a bug and keeps its traceback. ``--debug`` (anywhere on the command
line, taken out before the tool parses it) or ``DETIC_MEMORY_DEBUG=1`` shows the traceback of a mistake too.
"""
import os
import sys
from typing import Callable, Optional, Sequence

from .memory.state import MemoryCapacityError

__all__ = ["USER_ERRORS", "DEBUG_FLAG", "DEBUG_ENV", "run_tool", "error_line"]

USER_ERRORS = (OSError, ValueError, KeyError, MemoryCapacityError)
DEBUG_FLAG = "--debug"
DEBUG_ENV = "DETIC_MEMORY_DEBUG"


def error_line(prog: str, error: BaseException) -> str:
    """``error`` as the one line a tool prints: its message (a ``KeyError``'s without the quotes its ``str`` adds),
    its lines joined."""
    if isinstance(error, KeyError) and len(error.args) == 1 and isinstance(error.args[0], str):
        message = error.args[0]
    elif isinstance(error, OSError) and error.filename is not None and error.strerror:
        message = f"{error.filename}: {error.strerror}"
    else:
        message = str(error) or type(error).__name__
    return f"{prog}: error: " + " ".join(part.strip() for part in message.splitlines() if part.strip())


def run_tool(main: Callable[[list], Optional[int]], argv: Optional[Sequence[str]] = None,
             prog: Optional[str] = None) -> int:
    """``main(argv)`` (default: the command line) with a user's mistake printed as one line; returns the exit code
    (``main``'s, 0 for None, 2 for a mistake, 130 for Ctrl-C)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    prog = prog or os.path.basename(sys.argv[0]) or "detic_memory"
    debug = DEBUG_FLAG in argv or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    argv = [a for a in argv if a != DEBUG_FLAG]
    try:
        code = main(argv)
    except USER_ERRORS as e:
        if debug:
            raise
        print(error_line(prog, e) + f" (traceback: {DEBUG_FLAG})", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return 0 if code is None else int(code)
