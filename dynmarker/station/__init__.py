"""The ground station: its pipeline, its display policy and the drivers that run it.

``pipeline`` is the per-frame step every mode shares; ``sim_fast`` and
``sim_realtime`` drive it against the simulated world (virtual clock and
links, or real time over real WebSockets); ``run`` drives it against real
hardware and ``serve`` runs displays without a vehicle.
"""
