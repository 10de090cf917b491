"""The service's own errors, beside the library's tree: each maps to one status in
:mod:`geolocate.serve.problems`."""

from geolocate.errors import GeolocateError


class Busy(GeolocateError):
    """The root's queue is full: try again shortly (503 with Retry-After)."""

    def __init__(self, held: int, retry_after_s: int) -> None:
        self.retry_after_s = retry_after_s
        super().__init__(
            f"the server is busy: {held} queries are queued, the most it holds "
            f"(--max-queue); retry in {retry_after_s} s"
        )


class QueryTimeout(GeolocateError):
    """A query took longer than --timeout (504)."""

    def __init__(self, timeout_s: float) -> None:
        super().__init__(f"the query took longer than the server's --timeout of {timeout_s:g} s")


class Draining(GeolocateError):
    """The server is shutting down: in-flight requests finish, new ones are refused."""

    def __init__(self) -> None:
        super().__init__("the server is shutting down: retry on another root or later")


class NotServed(GeolocateError):
    """The collection exists, but this server was started without it (404)."""

    def __init__(self, name: str, served: list[str]) -> None:
        super().__init__(
            f"collection {name!r} is not served here (served: {', '.join(served) or 'none'}): "
            f"start `geolocate serve -c {name}` to serve it"
        )


class ImageNotFound(GeolocateError):
    """No such image in the collection, or its photo is no longer where it was ingested."""


class TooLarge(GeolocateError):
    """The upload is over --max-bytes (413)."""
