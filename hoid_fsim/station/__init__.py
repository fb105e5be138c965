"""The experimenter's live monitoring station: bus messages -> per-station views (``state``, no
I/O) -> a small web service pushing them to browsers over a WebSocket (``server``)."""
