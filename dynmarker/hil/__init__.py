"""Hardware in the loop: the simulated vehicle as a separate process that speaks
MAVLink like an autopilot and serves its camera as a stream, so the station's
unmodified ``run`` path flies it (``dynmarker-station sim --vehicle-link mavlink``)."""
