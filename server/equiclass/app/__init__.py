"""The local compute server: Hops, compute_rhino3d-compatible routes, REST and jobs."""

#: Default port of ``equiclass serve``: not 5000 (macOS AirPlay) and not 6500 (rhino.compute).
DEFAULT_PORT = 8750
DEFAULT_HOST = "127.0.0.1"
#: Default number of waitress worker threads: they only decode, wait for a solver process and
#: encode, so several clients' solves (Hops sends up to 4 at once) can wait in line, with room for
#: health checks and job polling.
DEFAULT_THREADS = 16


def create_app(config=None):
    """The Flask application (see :func:`equiclass.app.factory.create_app`)."""
    from .factory import create_app as _create_app
    return _create_app(config)
