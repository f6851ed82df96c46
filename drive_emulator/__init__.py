"""drive_emulator package."""
