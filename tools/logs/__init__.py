"""The drive's 100 ms log as tables and files: columns, traces, atomic output."""
