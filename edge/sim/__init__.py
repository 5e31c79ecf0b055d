"""The scoring sprayer (issue 8): a simulated autopilot and sprayer on MAVLink that drives the
cart along a field strip, sprays where the targets tell it to, and scores that against the
field's ground truth.

- ``rig``: ``SimRig``, what the daemon gets from a ``sim:`` / ``link.url = "sim"`` config: the
  simulated camera and autopilot, the shared cart, and the run's score (the daemon itself imports
  nothing from here: it sees the rig through ``edge.rig.Rig``).
- ``camera``: ``SimCamera``, the simulated camera over a field file.
- ``drive``: a bounded strip driven in closed loop and scored (benchmarks, tests).
- ``motion``: the cart's speed profile and position s(t), shared with the simulated camera.
- ``nozzles``: the nozzle bar (positions, bands, spray footprint, valve latency).
- ``plan``: pure functions from received targets / relay commands to spray rectangles.
- ``sprayer``: ``ScoringSprayer``, the MAVLink peer (a ``SimAutopilot`` that sprays).
- ``score``: plants hit / missed, false sprays, herbicide use, position error, latency.
- ``picture``: the strip drawn top-down with plants, sprays and misses (PNG).
- ``green``: a green-pixel threshold detector (the low-cost sprayers' baseline).
- ``oracle``: a detector that returns the field's true plants (isolates geometry and timing).
"""
# Shared clock (``nutsedge run`` with ``camera.source = "sim:..."`` and ``link.url = "sim"``): the
# rig builds one ``CartMotion`` (constant ``sim.speed_mps`` from ``sim.start_x_m``, or the
# ``SimRig(motion=...)`` given), hands ``motion.position_m`` to the SimCamera and the motion
# to the ScoringSprayer, and starts it just before the camera's first frame. A frame shows the
# cart at s(t_capture) and the sprayer places a target at s(t_capture) + x, both from the same
# monotonic instant, so scoring compares the detector's and the geometry's answer, not two clocks.
# With ``sim.realtime = false`` frames are not paced (rendered as fast as the grabber reads them,
# the newest kept) but are still rendered at the shared clock's position at their capture
# instant: the comparison stays the same; only the frame rate differs (before, lockstep frames
# sat at k / fps while the odometer integrated wall-clock speed, so positions disagreed).
