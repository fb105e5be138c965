"""A human in the loop: the compensatory display's drawing, the stick's calibration and input
mapping, the evaluation of the button pushes, and the experimenter's session plan. No zenoh and
no window here: :mod:`hoid_fsim.nodes.display` moves the bytes and owns the window."""
