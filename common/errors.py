"""Errors a user can cause and fix: reported as one line, exit code 2, no traceback."""


class ConfigError(ValueError):
    """A configuration file or value is wrong; the message names the file and the key."""

    #: the longest ``problem`` shown; a longer one (a huge value quoted) is cut [characters]
    MAX_PROBLEM = 300

    def __init__(self, source: str, key: str, problem: str) -> None:
        if len(problem) > self.MAX_PROBLEM:
            problem = problem[: self.MAX_PROBLEM - 1] + "…"
        self.source, self.key, self.problem = source, key, problem
        super().__init__(f"{source}: {key}: {problem}")
