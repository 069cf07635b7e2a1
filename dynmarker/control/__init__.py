"""Pure decisions of the station (no clock, no I/O; ``now`` is always an argument).

* ``marker_controller``: which marker family and size the display shows.
* ``id_banks``: ids / WhyCon ratios that let a detection name its own config.
* ``timeline``: the a(t) timeline — which model to pair each frame with, or ambiguous.
* ``delays``: bounds on the paper's delays used by its waiting rules.
* ``pbvs``: the decoupled PBVS law and camera/body velocity conversion.
* ``landing``: the landing state machine on top of PBVS.
* ``predictor``: Kalman observer/predictor bridging the video delay.
"""
