"""Drive profiles: the TOML maps from the tuner's parameters to a drive's objects."""
