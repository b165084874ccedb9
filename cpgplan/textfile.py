"""Reading a user's text file, with errors that name the file."""

from __future__ import annotations

from pathlib import Path

from cpgplan.errors import ConfigError


def read_text(path, source: str | None = None) -> str:
    """The UTF-8 text of ``path`` (a leading BOM is dropped) or a ConfigError on field ``file``."""
    p = Path(path)
    src = str(path) if source is None else source
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(src, "file", f"no such file (looked for {p.absolute()})") from None
    except IsADirectoryError:
        raise ConfigError(src, "file", "is a directory, not a file") from None
    except OSError as e:
        raise ConfigError(src, "file", f"cannot be read ({e.strerror or e})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ConfigError(src, "file", f"is not UTF-8 text (bad byte at offset {e.start})") from None
