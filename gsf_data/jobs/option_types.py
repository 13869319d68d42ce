"""Click parameter types and checks shared by the three programs' commands.

Every option value is checked where click parses it, so a bad one is click's usage error
(exit 2, `error: Invalid value for '--x': ...`) before any work starts, never a traceback or a
NaN written into a manifest:

- `finite_float(...)`: a float that is finite (NaN and inf rejected), optionally within a
  range, like `click.FloatRange`, which lets NaN through (every comparison with NaN is false);
- `POSITIVE_INT`, `NON_NEGATIVE_INT`, `SEED`: integers where zero (or a negative) means
  nothing;
- `CommaList(item)`: "a,b,c" as a tuple, each item checked by `item` (e.g. `FINITE_FLOATS`,
  `NON_NEGATIVE_INTS`, `NAMES`);
- `ImageSize`, `FrameRange`, `NameValue`, `SPLIT_RATIOS`: "WxH", "START:STOP", "NAME=VALUE"
  and "train=0.7,val=0.15,test=0.15";
- `exclusive(*names)`, `requires(name, needed)` and `explicit(ctx, name)`: options that exclude
  each other, or that mean nothing without another (an option with a default counts only when
  the user gave it, `ctx.get_parameter_source`), are usage errors, not options silently
  ignored.

This module belongs to the command-line layer: its messages are click's, which name the
option themselves.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

import click
from click.core import ParameterSource

from gsf_data.store.splits import check_split_name, parse_split_ratios

F = TypeVar("F", bound=Callable[..., Any])

if TYPE_CHECKING:
    # generic in click >= 8.2's annotations; a plain class at run time in 8.1
    _ParamType = click.ParamType[Any]
else:
    _ParamType = click.ParamType


class FiniteFloat(click.FloatRange):
    """A finite float (NaN and +-inf are usage errors), optionally within [min, max] (open
    ends with min_open / max_open), as `click.FloatRange`."""

    name = "float"

    def _describe_range(self) -> str:
        # shown in --help beside the default; click's own reads "x<=None" without bounds
        if self.min is None and self.max is None:
            return "finite"
        return f"finite, {super()._describe_range()}"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        number = click.FLOAT.convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return super().convert(number, param, ctx)


def finite_float(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> FiniteFloat:
    """A `FiniteFloat` type within [low, high] (None: unbounded; *_open: that end excluded),
    e.g. `finite_float(0, 1)` for a fraction."""
    return FiniteFloat(low, high, min_open=low_open, max_open=high_open)


FINITE_FLOAT = finite_float()
# metres, seconds, widths: > 0
POSITIVE_FLOAT = finite_float(0.0, low_open=True)
# a share or a probability
FRACTION = finite_float(0.0, 1.0)
POSITIVE_INT = click.IntRange(min=1)
NON_NEGATIVE_INT = click.IntRange(min=0)
# numpy's SeedSequence and counter-based streams take non-negative seeds only
SEED = click.IntRange(min=0)


class CommaList(_ParamType):
    """A comma-separated list, "a,b,c" -> (a, b, c), each item converted by `item`.

    min_items: fewest items (0 allows the empty string, meaning none); unique: the same
    item twice is an error (a set of rings or cameras, not a multiset). Spaces around items
    are ignored; an empty item ("1,,2") is an error.
    """

    def __init__(self, item: _ParamType, *, min_items: int = 1, unique: bool = False) -> None:
        self.item = item
        self.min_items = min_items
        self.unique = unique
        self.name = f"comma-separated {item.name}s"

    # ctx is optional: click 8.1 passes only the parameter
    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str | None:
        return f"{self.item.name.upper().replace(' ', '_')},..."

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple | list):  # a default given as a sequence
            parts: Sequence[Any] = list(value)
        else:
            text = str(value).strip()
            parts = [] if text == "" else [p.strip() for p in text.split(",")]
        items = []
        for i, part in enumerate(parts):
            if isinstance(part, str) and part == "":
                self.fail(f"item {i + 1} of {value!r} is empty", param, ctx)
            try:
                items.append(self.item.convert(part, param, ctx))
            except click.BadParameter as e:
                self.fail(f"item {i + 1} of {value!r}: {e.message.rstrip('.')}", param, ctx)
        if len(items) < self.min_items:
            least = "one value" if self.min_items == 1 else f"{self.min_items} values"
            self.fail(f"expected at least {least}, got {value!r}", param, ctx)
        if self.unique and len(set(items)) != len(items):
            repeated = sorted({str(v) for v in items if items.count(v) > 1})
            self.fail(f"{', '.join(repeated)} given more than once in {value!r}", param, ctx)
        return tuple(items)


FINITE_FLOATS = CommaList(FINITE_FLOAT)
NON_NEGATIVE_INTS = CommaList(NON_NEGATIVE_INT, unique=True)
# sensor names; '' means none
NAMES = CommaList(click.STRING, min_items=0, unique=True)


class ImageSize(_ParamType):
    """Pixels as "WxH" -> (width, height), each at least `min_pixels` and at most
    `max_pixels` (an 8K frame's side by default: a larger image is a typo, and its
    buffers would not fit in memory)."""

    name = "WxH"

    def __init__(self, min_pixels: int = 1, max_pixels: int = 8192) -> None:
        self.min_pixels = min_pixels
        self.max_pixels = max_pixels

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        try:
            width, height = (int(v) for v in str(value).lower().split("x"))
        except ValueError:
            self.fail(f"expected WIDTHxHEIGHT such as 320x180, got {value!r}", param, ctx)
        if min(width, height) < self.min_pixels:
            least = f"{self.min_pixels}x{self.min_pixels}"
            self.fail(f"expected at least {least} pixels, got {value!r}", param, ctx)
        if max(width, height) > self.max_pixels:
            self.fail(
                f"expected at most {self.max_pixels} pixels a side, got {value!r}", param, ctx
            )
        return width, height


class FrameRange(_ParamType):
    """Frame ids as "START:STOP" (either side optional; "N" alone is N:N+1) -> (start, stop),
    0 <= start < stop; an open STOP is `OPEN_STOP`."""

    name = "START:STOP"
    OPEN_STOP = 2**62

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        start_text, sep, stop_text = str(value).strip().partition(":")
        try:
            start = int(start_text) if start_text.strip() else 0
            stop = (int(stop_text) if stop_text.strip() else self.OPEN_STOP) if sep else start + 1
        except ValueError:
            self.fail(f"expected START:STOP frame ids such as 0:10, got {value!r}", param, ctx)
        if start < 0 or stop <= start:
            self.fail(f"expected 0 <= START < STOP, got {value!r}", param, ctx)
        return start, stop


class NameValue(_ParamType):
    """A pair as "NAME=VALUE" -> (name, value), both non-empty."""

    name = "NAME=VALUE"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        name, sep, rest = str(value).partition("=")
        if not sep or not name.strip() or not rest.strip():
            self.fail(f"expected NAME=VALUE, got {value!r}", param, ctx)
        return name.strip(), rest.strip()


class SplitRatiosType(_ParamType):
    """Split ratios as "train=0.7,val=0.15,test=0.15" (`store.splits.parse_split_ratios`)."""

    name = "NAME=RATIO,..."

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        try:
            return parse_split_ratios(str(value), "")
        except ValueError as e:
            self.fail(str(e).removeprefix(": "), param, ctx)


SPLIT_RATIOS = SplitRatiosType()


class InputSplit(_ParamType):
    """ "[INPUT=]SPLIT" -> (INPUT or None, SPLIT): the split of one input, or of all."""

    name = "[INPUT=]SPLIT"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        target, sep, split = str(value).rpartition("=")
        if (sep and not target.strip()) or not split.strip():
            self.fail(f"expected SPLIT or INPUT=SPLIT, got {value!r}", param, ctx)
        try:
            check_split_name(split.strip(), "")
        except ValueError as e:
            self.fail(str(e).removeprefix(": "), param, ctx)
        return (target.strip() if sep else None), split.strip()


def explicit(ctx: click.Context, name: str) -> bool:
    """Whether the user gave parameter `name` (command line or environment), not its default."""
    source = ctx.get_parameter_source(name)
    return source in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)


def option_flag(ctx: click.Context, name: str) -> str:
    """The longest flag of parameter `name` of ctx's command ("--keep-beams")."""
    for param in ctx.command.params:
        if param.name == name:
            return max(param.opts, key=len)
    return name


def check_exclusive(ctx: click.Context, names: Sequence[str]) -> None:
    """A usage error when the user gave more than one of the parameters `names`."""
    given = [option_flag(ctx, n) for n in names if explicit(ctx, n)]
    if len(given) > 1:
        every = ", ".join(option_flag(ctx, n) for n in names)
        raise click.UsageError(
            f"{' and '.join(given)} exclude each other; give at most one of {every}", ctx
        )


def exclusive(*names: str) -> Callable[[F], F]:
    """Decorate a command (below its options) so that giving more than one of the parameters
    `names` is a usage error, checked before the command runs."""

    def decorate(command: F) -> F:
        @functools.wraps(command)
        def checked(*args: Any, **kwargs: Any) -> Any:
            check_exclusive(click.get_current_context(), names)
            return command(*args, **kwargs)

        return checked  # type: ignore[return-value]

    return decorate


def check_requires(ctx: click.Context, name: str, needed: str) -> None:
    """A usage error when the user gave parameter `name` but `needed` has no value (None or
    empty), so that `name` would be ignored."""
    if explicit(ctx, name) and not ctx.params.get(needed):
        raise click.UsageError(
            f"{option_flag(ctx, name)} applies only with {option_flag(ctx, needed)}", ctx
        )


def check_ignored_with(ctx: click.Context, name: str, other: str, values: Sequence[Any]) -> None:
    """A usage error when the user gave parameter `name` while `other`'s value is one of
    `values`, with which `name` means nothing (it would be silently ignored)."""
    value = ctx.params.get(other)
    if explicit(ctx, name) and value in values:
        shown = str(value).lower() if isinstance(value, bool) else value
        setting = (
            f"{option_flag(ctx, other)}"
            if isinstance(value, bool)
            else (f"{option_flag(ctx, other)} {shown}")
        )
        raise click.UsageError(
            f"{option_flag(ctx, name)} means nothing with {setting}; expected one or the other",
            ctx,
        )


def ignored_with(name: str, other: str, *values: Any) -> Callable[[F], F]:
    """Decorate a command (below its options) so that giving parameter `name` while `other`
    has one of `values` is a usage error (`check_ignored_with`), checked before it runs."""

    def decorate(command: F) -> F:
        @functools.wraps(command)
        def checked(*args: Any, **kwargs: Any) -> Any:
            check_ignored_with(click.get_current_context(), name, other, values)
            return command(*args, **kwargs)

        return checked  # type: ignore[return-value]

    return decorate


def requires(name: str, needed: str) -> Callable[[F], F]:
    """Decorate a command (below its options) so that giving parameter `name` without a value
    for `needed` is a usage error, checked before the command runs."""

    def decorate(command: F) -> F:
        @functools.wraps(command)
        def checked(*args: Any, **kwargs: Any) -> Any:
            check_requires(click.get_current_context(), name, needed)
            return command(*args, **kwargs)

        return checked  # type: ignore[return-value]

    return decorate
