"""How every command of the project ends when something is wrong: one line that names the input and what to change,
exit code 2 for bad usage and 1 for a failure at run time; the traceback only with `--debug` or `DELTAWAM_DEBUG=1`.

    def main(argv=None) -> int:
        return run_cli("deltatok", parse, argv)   # parse(argv) -> the command, ready to run (a function of nothing)
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable
from typing import Any

USAGE, FAILURE, INTERRUPTED = 2, 1, 130
DEBUG_FLAG, DEBUG_ENV = "--debug", "DELTAWAM_DEBUG"


class UsageError(ValueError):
    """Bad usage, wherever it is found: exit 2. Any ValueError raised while the command line is parsed (a config's
    `__post_init__` refusing a field) counts as one."""


def one_line(error: BaseException) -> str:
    """The error as one line; an OSError says which file, and a type the project does not raise itself says its name."""
    if isinstance(error, OSError) and error.filename is not None:
        text = f"{error.filename}: {error.strerror or error}"
    else:
        text = str(error).strip()
    text = " ".join(text.split()) or type(error).__name__
    if not isinstance(error, ValueError | OSError | LookupError | RuntimeError | ConnectionError | TimeoutError):
        text = f"{type(error).__name__}: {text} (unexpected: {DEBUG_FLAG} shows where)"
    return text


def run_cli(prog: str, parse: Callable[[list[str]], Callable[[], Any]], argv: list[str] | None = None) -> int:
    """Parse `argv` into a command and run it; what it returns is the exit code if it is an int, else 0."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = DEBUG_FLAG in argv or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    argv = [a for a in argv if a != DEBUG_FLAG]
    try:
        try:
            command = parse(argv)
        except ValueError as e:
            raise UsageError(str(e)) from e
        result = command()
    except KeyboardInterrupt:
        return _fail(prog, "interrupted", INTERRUPTED, None)
    except UsageError as e:
        return _fail(prog, one_line(e), USAGE, e if debug else None)
    except Exception as e:  # noqa: BLE001  (the one place every command's failure is turned into its line)
        return _fail(prog, one_line(e), FAILURE, e if debug else None)
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def _fail(prog: str, line: str, code: int, error: BaseException | None) -> int:
    if error is not None:
        traceback.print_exception(error)
    print(f"{prog}: {line}", file=sys.stderr)
    return code
