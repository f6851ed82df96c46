"""The `servotune` subcommands: one module per subcommand, each with ``register(sub)``."""
