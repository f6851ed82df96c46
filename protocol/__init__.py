"""CANopen CiA 301 communication and CiA 402 drive-profile tables for python-can.

Wire formats (``formats``), COB-IDs (``cobid``), the object dictionary (``od``), SDO server
and client (``sdo``), the python-can adapter (``canbus``), NMT, heartbeat, SYNC, EMCY, PDO,
CiA 402 (``cia402``) and EDS export (``eds``). Every exception derives from
``protocol.errors.ProtocolError``. This package imports nothing else of the project.
See docs/protocol.md for what of CiA 301 is implemented.
"""
