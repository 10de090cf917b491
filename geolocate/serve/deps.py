"""What handlers take through ``Depends``: the root's runtime and settings."""

from typing import Annotated

from fastapi import Depends, Request

from geolocate.serve.runtime import Runtime
from geolocate.serve.settings import ServeSettings


def _runtime(request: Request) -> Runtime:
    runtime: Runtime = request.app.state.runtime
    return runtime


def _settings(request: Request) -> ServeSettings:
    settings: ServeSettings = request.app.state.settings
    return settings


RuntimeDep = Annotated[Runtime, Depends(_runtime)]
SettingsDep = Annotated[ServeSettings, Depends(_settings)]
