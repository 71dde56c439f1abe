"""The error types of a refused experiment config or results folder."""

from __future__ import annotations


def short_repr(value, limit: int = 120) -> str:
    """``repr(value)``, cut to about ``limit`` characters (a message quotes a value, not a megabyte)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


class ConfigError(ValueError):
    """An invalid experiment config. ``problems``: list of ``(dotted_path, message)``."""

    head = "invalid config"

    def __init__(self, problems: list[tuple[str, str]], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        head = f"{self.head} {source}" if source else self.head
        lines = [f"  {path or '<top>'}: {msg}" for path, msg in self.problems]
        super().__init__(head + ":\n" + "\n".join(lines))


class FolderError(ConfigError):
    """A results folder that this run cannot use: it holds another experiment (``problems`` name
    the keys that differ), its user files changed, or it cannot be created or written."""

    head = "cannot use the results folder"


class FolderBusy(RuntimeError):
    """Another ``clx run`` holds the results folder's lock (the message says who)."""


class ConfigWarning(UserWarning):
    """A config that runs but measures less than it seems to (e.g. stack instants after t1)."""
