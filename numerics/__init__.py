"""Shared numerics, pure numpy: used by the emulator and the tools alike.

``linalg.expm`` is the matrix exponential behind the emulator's exact zero-order-hold
discretisation and the tools' model simulation. This package imports nothing else of the
project, so neither side learns the other's code through it.
"""
