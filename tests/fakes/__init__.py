"""Test-only stand-ins that satisfy the project's interfaces (never used by the real path)."""
