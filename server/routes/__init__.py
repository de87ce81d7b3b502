"""REST routes: `status` (read-only views) and `commands` (state-changing calls)."""
