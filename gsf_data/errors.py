"""The one exception raised for a dataset, or data meant for one, that breaks the format."""

from __future__ import annotations


class DatasetError(ValueError):
    """A dataset on disk (or a table written into one) that does not follow `docs/format.md`.

    The message names the file or component, the column or field, and what was expected, so
    the CLI can print it as it is, without a traceback.
    """
