"""The icpg service: a fixed-rate CPG loop behind a FastAPI REST + websocket API.

Modules: `config` (settings), `loop` (the real-time thread, knows nothing about HTTP),
`controller` (the single command path), `storage` (the session history: SQLite or
PostgreSQL), `recording` (ring buffer of the trajectory), `app`/`routes`/`ws` (HTTP), `cli`
(`icpg serve`).
"""
