"""The session's ways to a drive: the DriveLink interface and one module per transport."""
