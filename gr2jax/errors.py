"""The two kinds of error a command line reports without a traceback, and the exit statuses.

- `InputError`: input the user can mend (an option, a path, a dataset, a checkpoint). The
  message names what is wrong and what was expected; the command exits 2. ConfigError,
  DatasetError, DataError, BatchError and CheckpointError are InputErrors; so, for a command,
  is an OSError (a path that is missing, unreadable or already taken).
- `JobFailed`: the input was fine but the job could not finish (a loss gone non-finite, no
  successful rollout to write); the command exits 1 and the message says what was kept.
- A job paused by its time limit exits `PAUSED_EXIT_STATUS` (75) with its work saved.

Anything else is a bug and keeps its traceback. No imports: every module can raise these.
"""

import sys
from collections.abc import Callable
from pathlib import Path

INPUT_ERROR_STATUS = 2
JOB_FAILED_STATUS = 1
# A time-boxed job (max_seconds=) that stopped with its work saved; the same command resumes.
# 75 is EX_TEMPFAIL in sysexits.h: "try again later".
PAUSED_EXIT_STATUS = 75


class InputError(ValueError):
    """Input the user can mend; the message says what was expected."""


class JobFailed(RuntimeError):
    """A job that could not finish on valid input; the message says what was kept."""


# What a command line reports in one line with exit status 2.
INPUT_ERRORS = (InputError, OSError)


def describe(e: BaseException) -> str:
    """The one line for an input error: OSError's "[Errno 17] File exists: 'x'" for a folder
    option (run_dir=, out=, tokenizer=) that names a file becomes a sentence saying so."""
    filename = getattr(e, "filename", None)
    if isinstance(e, FileExistsError | NotADirectoryError) and filename:
        path = Path(filename)
        files = [p for p in (path, *path.parents) if p.is_file()]
        if files:
            return f"{files[0]} is a file, where a folder was expected ({filename})"
    return str(e)


def check_folder(path: str | Path, option: str) -> None:
    """An InputError where a folder option names an existing file (a run, a tokenizer, an
    output), before anything is trained or written there."""
    if Path(path).is_file():
        raise InputError(f"{option}={path} is a file, where a folder was expected")


def report_errors(name: str, body: Callable[[], int]) -> int:
    """`body()`'s exit status, or, for an InputError / OSError or a JobFailed, the message on
    stderr as `name: ...` and exit status 2 or 1. Other exceptions propagate (a bug)."""
    try:
        return body()
    except INPUT_ERRORS as e:
        print(f"{name}: {describe(e)}", file=sys.stderr)
        return INPUT_ERROR_STATUS
    except JobFailed as e:
        print(f"{name}: {e}", file=sys.stderr)
        return JOB_FAILED_STATUS
