"""What every command reads from the typer context: the Settings the root callback built."""

import typer

from geolocate.config import Settings


def settings_of(ctx: typer.Context) -> Settings:
    settings = ctx.find_root().obj
    assert isinstance(settings, Settings)
    return settings
