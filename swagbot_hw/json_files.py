"""Reading a JSON file a user named on the command line: every failure is one line that
names the file (`swagbot eval`, `swagbot plan`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from swagbot_hw.errors import UsageError


def read_json_file(path: Path) -> Any:
    """The JSON content of `path`.

    Raises:
        UsageError: the file is missing, unreadable or not JSON; the message names it.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as error:
        raise UsageError(f"{path}: no such file or directory") from error
    except (OSError, UnicodeDecodeError) as error:
        reason = getattr(error, "strerror", None) or str(error)
        raise UsageError(f"{path}: cannot be read ({reason})") from error
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise UsageError(
            f"{path}: not JSON ({error.msg} at line {error.lineno} column {error.colno})"
        ) from error


def one_line(text: str) -> str:
    """`text` with its line breaks and runs of spaces folded (an error message for a
    terminal line)."""
    return " ".join(text.replace("\n", "; ").split())
