"""How gsf's three programs (`gsf-data`, `gsf-model`, `gsf-eval`) run and report errors.

Every program is a `Program` (a click group) and follows one convention:

- a user error (`GsfError`, or an OS error on a path the user gave: permission denied, a file
  where a directory was expected, disk full) prints exactly one line `error: <sentence>` on
  stderr and exits 1;
- a bad option or argument prints one line `error: <click's message> (see 'PROG --help')`
  and exits 2;
- anything else is a bug: one line `error: unexpected <Type>: <message>` with "run with --debug
  for the traceback", exit 1; `--debug` (anywhere on the command line) or `GSF_DEBUG=1` prints
  the traceback of every error;
- `--quiet` (anywhere on the command line) silences progress bars (`gsf_data.progress`);
- `--version` prints the version.
"""

from __future__ import annotations

import errno
import gc
import os
import sys
import traceback
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, NoReturn

import click

from gsf import __version__
from gsf_data import progress
from gsf_data.errors import GsfError
from gsf_data.jobs.numba_startup import skip_blas_probe

DEBUG_ENV = "GSF_DEBUG"
# optional dependencies (pyproject's extras) by the module a command fails to import
EXTRAS = {
    "torch": "model",
    "open3d": "sim",
    "ray": "ray",
}
# flags every program takes anywhere on its command line (before a lone "--")
_GLOBAL_FLAGS = ("--debug", "--quiet")


class Program(click.Group):
    """A click group that applies the error convention above to every command under it.

    `main` is what both the console script and click's CliRunner call, so tests see exactly
    what a user sees.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # declared so that --help lists them; `main` takes them out of the arguments first
        self.params += [
            click.Option(
                ["--debug"], is_flag=True, expose_value=False, help="Show tracebacks of errors."
            ),
            click.Option(["--quiet"], is_flag=True, expose_value=False, help="No progress bars."),
        ]
        click.version_option(__version__, "--version", message="%(prog)s %(version)s")(self)

    def main(  # always exits, like click's standalone mode
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> NoReturn:
        given = list(sys.argv[1:] if args is None else args)
        rest, flags = split_global_flags(given)
        debug = "--debug" in flags or os.environ.get(DEBUG_ENV, "") not in ("", "0")
        # the switch is this command's: restored after it, for a caller running several
        # commands in one process (a notebook, a test)
        was_quiet = progress.set_quiet("--quiet" in flags)
        try:
            status = super().main(rest, prog_name, complete_var, standalone_mode=False, **extra)
        except BaseException as error:  # the one place where errors end
            status = report(
                error, debug=debug, options=self.option_flags(rest), out=_out_argument(rest)
            )
        finally:
            progress.set_quiet(was_quiet)
        sys.exit(status if isinstance(status, int) else 0)

    def option_flags(self, args: Sequence[str]) -> dict[str, str]:
        """The option of each parameter name ({"azimuth_subsample": "--azimuth-subsample"})
        of the command `args` invoke (and of the group itself)."""
        params = list(self.params)
        command = next((self.commands[a] for a in args if a in self.commands), None)
        if command is not None:
            params += command.params
        return {
            p.name: max(p.opts, key=len)
            for p in params
            if isinstance(p, click.Option) and p.name is not None
        }


_FULL_DISK = (errno.ENOSPC, errno.EDQUOT)


def _out_argument(args: Sequence[str]) -> str | None:
    """The value of an `--out` among a command's arguments (--out X or --out=X), or None."""
    for i, arg in enumerate(args):
        if arg == "--out" and i + 1 < len(args):
            return args[i + 1]
        if arg.startswith("--out="):
            return arg.removeprefix("--out=")
    return None


def split_global_flags(args: Sequence[str]) -> tuple[list[str], set[str]]:
    """`args` without the global flags (those before a lone "--"), and the flags found."""
    rest: list[str] = []
    flags: set[str] = set()
    for i, arg in enumerate(args):
        if arg == "--":
            rest += args[i:]
            break
        if arg in _GLOBAL_FLAGS:
            flags.add(arg)
        else:
            rest.append(arg)
    return rest, flags


def report(
    error: BaseException,
    *,
    debug: bool,
    options: Mapping[str, str] | None = None,
    out: str | None = None,
) -> int:
    """Print `error` by the convention (one `error:` line on stderr); its exit status.

    options: the command's option flag of each parameter name, to name a `GsfError`'s field
    by the flag that sets it. out: the command's --out, named by an OS error of a full disk
    that names no file (pyarrow's and zlib's writers give none).
    """
    if isinstance(error, SystemExit):
        # a command that printed its own errors and chose its status
        return error.code if isinstance(error.code, int) else 1
    if debug and not isinstance(error, click.exceptions.Exit):
        traceback.print_exception(type(error), error, error.__traceback__, file=sys.stderr)
    if isinstance(error, click.exceptions.Exit):
        return error.exit_code
    if isinstance(error, click.UsageError):
        where = error.ctx.command_path if error.ctx is not None else None
        hint = f" (see '{where} --help')" if where else ""
        _error_line(f"{error.format_message()}{hint}")
        return 2
    if isinstance(error, click.Abort | KeyboardInterrupt):
        _error_line("interrupted")
        return 130
    if isinstance(error, click.ClickException):
        _error_line(error.format_message())
        return error.exit_code
    if isinstance(error, GsfError):
        flag = None if error.field is None or options is None else options.get(error.field)
        _error_line(str(error) if flag is None else f"{flag}: {error.problem}")
        return 1
    missing = missing_extra(error)
    if missing is not None:
        _error_line(missing)
        return 1
    if isinstance(error, OSError):
        _error_line(describe_os_error(error, out))
        return 1
    suffix = "" if debug else "; run with --debug for the traceback"
    _error_line(f"unexpected {type(error).__name__}: {error}{suffix}")
    return 1


def describe_os_error(error: OSError, out: str | None = None) -> str:
    """'PATH: reason' for an OS error on a path (permission denied, not a directory, ...); a
    full disk that names no path names the output `out` being written."""
    reason = error.strerror or str(error)
    paths = [p for p in (error.filename, error.filename2) if p is not None]
    full = error.errno in _FULL_DISK or any(f"errno {n}]" in str(error) for n in _FULL_DISK)
    if not paths and full and out is not None:
        return (
            f"{out}: no space left on its device while writing it ({reason}); expected room "
            "for the output (nothing half-written is in place: free space and rerun)"
        )
    if not paths:
        return reason
    return f"{' -> '.join(os.fsdecode(p) for p in paths)}: {reason}"


def missing_extra(error: BaseException) -> str | None:
    """What to install, when `error` is the import of an optional dependency; else None."""
    if not isinstance(error, ModuleNotFoundError) or error.name is None:
        return None
    top = error.name.split(".")[0]
    extra = EXTRAS.get(top)
    if extra is None:
        return None
    hint = " --extra-index-url https://download.pytorch.org/whl/cpu" if extra == "model" else ""
    return (
        f"this command needs {top}, which is not installed; install gsf's {extra!r} extra: "
        f"pip install 'gsf[{extra}]'{hint}"
    )


@contextmanager
def user_errors(*kinds: type[Exception]) -> Iterator[None]:
    """Treat `kinds` raised inside as user errors (GsfError), for library calls whose
    ValueErrors are known to describe the user's input (a spec validating its values)."""
    try:
        yield
    except GsfError:
        raise
    except kinds as e:
        raise GsfError(str(e)) from e


def _error_line(message: str) -> None:
    # exactly one line, whatever the message's own line breaks
    click.echo(f"error: {' '.join(message.split())}", err=True)


def run(group: click.Group) -> None:
    """Run `group` on this process's command line (sys.argv) as the process's whole job.

    A command's process is short-lived and its imports (numba, pyarrow, torch: ~100k objects)
    live until it exits, so they are frozen out of the cyclic garbage collector first
    (`gc.freeze`): the full collections a long command makes no longer walk them. What the
    command made is frozen on the way out too, as the interpreter's final collections would
    otherwise spend ~0.15 s walking objects the process is about to drop. Nothing relies on
    collection at exit: commands close and publish their files themselves.

    The first numba kernel of the process skips numba's scipy import (`numba_startup`).
    """
    skip_blas_probe()
    gc.freeze()
    try:
        group()
    finally:
        gc.freeze()
