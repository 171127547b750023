"""Errors a user can cause and fix: reported as one line, exit code 2, no traceback."""

#: the longest part (file, key or problem) of an error line; a longer one (a huge value
#: quoted, a huge key or path) is cut [characters]
MAX_PART = 300


def cut(text: str, limit: int = MAX_PART) -> str:
    """``text``, cut to ``limit`` characters with an ellipsis if longer."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def internal_error(exc: BaseException) -> str:
    """A defect (not an error a user can cause), in words: the one line that names the
    exception's class, whose kind helps whoever fixes it."""
    return f"internal error ({type(exc).__name__}: {exc})"


class ConfigError(ValueError):
    """A configuration file or value is wrong; the message names the file and the key. Each
    part is cut to :data:`MAX_PART` characters (:func:`cut`)."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source, self.key, self.problem = cut(source), cut(key), cut(problem)
        super().__init__(f"{self.source}: {self.key}: {self.problem}")
