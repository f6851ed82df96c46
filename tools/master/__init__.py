"""The cyclic master: SYNC-driven streaming of set-points to drives over CANopen."""
