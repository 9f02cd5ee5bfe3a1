"""The browser viewer: a local web server that runs a scenario (or plays a recording back)
and streams its frames to a page drawn on a canvas.

`beaconforage view SCENARIO` and `beaconforage view --replay FILE` start it; from Python:

    >>> from beaconforage.viewer import LiveSource, serve
    >>> serve(LiveSource.start("scenarios/defaults.toml", [], seed=1))  # doctest: +SKIP

The page (`static/`) is plain HTML, CSS and JavaScript: no build step.
"""

from beaconforage.viewer.server import LiveSource, ReplaySource, make_app, serve

__all__ = ["LiveSource", "ReplaySource", "make_app", "serve"]
