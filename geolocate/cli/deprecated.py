"""Old option spellings, kept working for one release with a warning on stderr.

:data:`RENAMED` lists, per command, the spellings that changed; the command groups rewrite
them before parsing (:func:`rewrite`, called from :class:`~geolocate.cli.group.Group`), so
a command declares only its current options. An option whose meaning changed, not just its
name, stays declared (hidden) and calls :func:`warn` itself.
"""

from rich.console import Console

err = Console(stderr=True, highlight=False, soft_wrap=True)

RENAMED: dict[str, dict[str, str]] = {
    "evaluate": {"--out": "--output", "--k": "--top-k"},
    "report": {"--out": "--output"},
    "demo": {"--out": "--output"},
    "query": {"--save-matches": "--output", "--top": "--top-k"},
    "cells build": {"--workers": "--connections"},
    "cells stats": {"--plot": "--output"},
}

# A short flag that changed its meaning: the old one took a value, the new one is a flag,
# so a following value (not an option, not a run id) tells the old use apart.
SHORT_MOVED: dict[str, dict[str, str]] = {"evaluate": {"-q": "--queries"}}


def warn(old: str, new: str) -> None:
    """The one deprecation warning: what was typed, what to type instead."""
    err.print(f"warning: {old} is deprecated and goes in the next release: use {new}")


def rewrite(command: str, args: list[str]) -> list[str]:
    """``args`` of ``command`` ("cells build") with old spellings replaced (each warned)."""
    renamed = RENAMED.get(command, {})
    moved = SHORT_MOVED.get(command, {})
    if not renamed and not moved:
        return args
    out: list[str] = []
    for i, arg in enumerate(args):
        if arg == "--":
            return out + args[i:]
        name, eq, value = arg.partition("=")
        if name in renamed:
            warn(name, renamed[name])
            out.append(renamed[name] + eq + value)
        elif arg in moved and _takes_value(args, i):
            warn(f"{arg} VALUE", f"{moved[arg]} VALUE ({arg} now means --quiet)")
            out.append(moved[arg])
        else:
            out.append(arg)
    return out


def _takes_value(args: list[str], i: int) -> bool:
    following = args[i + 1] if i + 1 < len(args) else ""
    return bool(following) and not following.startswith("-") and not following.isdigit()
