"""Tools that start an emulated drive in-process (no bus): the sim link, offline runs."""
