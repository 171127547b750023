"""Errors a user can cause and fix: reported as one line, exit code 2, no traceback."""


class ConfigError(ValueError):
    """A configuration file or value is wrong; the message names the file and the key."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source, self.key, self.problem = source, key, problem
        super().__init__(f"{source}: {key}: {problem}")
