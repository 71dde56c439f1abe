"""The one error type of a refused experiment config."""

from __future__ import annotations


class ConfigError(ValueError):
    """An invalid experiment config. ``problems``: list of ``(dotted_path, message)``."""

    def __init__(self, problems: list[tuple[str, str]], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        head = f"invalid config {source}" if source else "invalid config"
        lines = [f"  {path or '<top>'}: {msg}" for path, msg in self.problems]
        super().__init__(head + ":\n" + "\n".join(lines))
