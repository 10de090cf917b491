"""Counts in words, for messages: "1 cell", "2 cells", "1,204 images"."""


def plural(n: int, word: str, many: str | None = None) -> str:
    """``n`` and ``word``, in the plural (``many``, else word + "s") unless n is 1."""
    return f"{n:,} {word if n == 1 else (many or word + 's')}"
