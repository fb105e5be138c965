"""The simulation layer under both the in-process experiment and the bus nodes: run
specifications, :func:`~.loop.prepare` and the one closed loop (:func:`~.loop.loop`)."""
