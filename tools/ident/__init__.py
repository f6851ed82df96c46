"""Identification and validation over the bus: the frequency sweep over CANopen, the gain sets
run through the cyclic master, and the jobs behind `servotune identify / optimize / validate`.
The numerics they use are in ``tools.model``.
"""
